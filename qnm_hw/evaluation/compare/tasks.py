"""One unit of work of a comparison: train one (algorithm, seed) as a normal run directory.

After training, the run is evaluated by the comparison's protocol: ``eval_episodes`` greedy
episodes (default 10) on the run's evaluation seeds (``episode_seed(seed, k, evaluation=True)``,
a different branch of the seed tree from every training episode, so disjoint from training)
in the training world, and as many on unseen worlds (``world_seed=None``: a new forest per
episode), written to :data:`PROTOCOL_FILES` in the run directory. A run counts as finished
only when both files exist, so a compare killed during the protocol redoes just that part.

A :class:`RunTask` is plain data (the resolved config as a JSON-able table), so it crosses
process and machine boundaries unchanged (spawned processes, Ray workers). :func:`run_task`
is the worker: it reuses a finished run (its final checkpoint exists and verifies), resumes
a partial one from its newest verified checkpoint, or trains from scratch, always through
:func:`qnm_hw.runs.driver.train`, so every run of a comparison is locked, checkpointed and
resumable on its own (``qnm-hw resume --run DIR/runs/ALGO/seed-K``).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import pydantic

from qnm_hw.core.atomic import read_regular, read_text_regular
from qnm_hw.core.config import RunConfig, load_config, read_config_file
from qnm_hw.core.errors import ConfigError, FileFormatError, UserError
from qnm_hw.core.lockstep import Lockstep, Member
from qnm_hw.core.parsing import loads_json
from qnm_hw.evaluation.compare.executors import error_line
from qnm_hw.evaluation.plots import MAX_CSV_BYTES
from qnm_hw.evaluation.robustness.runner import robustness
from qnm_hw.runs.directory import RunDirectory
from qnm_hw.runs.driver import EPISODE_COLUMNS, evaluate_run, train

#: The protocol's evaluation files in each run directory: the training world, unseen worlds.
PROTOCOL_FILES = {"eval": "evaluations/protocol.csv", "unseen": "evaluations/protocol-unseen.csv"}
#: Evaluation episodes per (run, world set) of the protocol.
PROTOCOL_EPISODES = 10


@dataclass(frozen=True)
class RunTask:
    """Train ``algo`` with ``seed`` into ``out``.

    Attributes:
        algo: Comparison row: an algorithm name or an ablation variant (``hybrid~fusion``).
        seed: Master seed of the run.
        out: The run directory.
        config: The resolved run config (``RunConfig.model_dump(mode="json")``).
        eval_episodes: Episodes of each protocol evaluation (0: none).
        robustness: ``--perturb`` SPECs of the opt-in robustness evaluation of the final
            policy, ``eval_episodes`` episodes per condition (empty: none).
    """

    algo: str
    seed: int
    out: str
    config: dict[str, Any]
    eval_episodes: int = PROTOCOL_EPISODES
    robustness: tuple[str, ...] = ()


def final_tag(episodes: int) -> str:
    """Tag of a run's last checkpoint (``runs.train`` always writes it)."""
    return f"ep-{episodes:06d}"


def is_finished(run_dir: str | Path, episodes: int) -> bool:
    """Whether the run's final checkpoint exists and verifies."""
    rd = RunDirectory(run_dir)
    tag = final_tag(episodes)
    if tag not in rd.checkpoint_tags() or not (rd.path / "eval.csv").is_file():
        return False
    try:
        rd.verify_checkpoint(tag)
    except FileFormatError:
        return False
    return True


def _same_config(run_dir: Path, wanted: dict[str, Any]) -> bool:
    """Whether the run's saved config is ``wanted``, keys added since it was saved at defaults.

    A key added to the config later (an option whose default keeps the earlier behaviour) is
    absent from the files of runs saved before it; validating the saved table fills it with the
    config model's default -- not a preset's -- so such runs stay reusable, while a preset that
    sets the new key otherwise still refuses them. A saved file that no longer validates (a
    removed key) is a different config.
    """
    saved = read_config_file(run_dir / "config.toml")
    try:
        saved = RunConfig.model_validate(saved).model_dump(mode="json")
    except (pydantic.ValidationError, ConfigError):
        return False
    return _normalise(saved) == _normalise(wanted)


def _normalise(data: Any) -> Any:
    """``data`` as the saved config.toml holds it: tuples as lists, unset (None) keys absent.

    TOML has neither tuples nor null, so a planned config with e.g. ``calibration = None``
    must compare equal to the saved file that omits the key.
    """
    if isinstance(data, dict):
        return {k: _normalise(v) for k, v in sorted(data.items()) if v is not None}
    if isinstance(data, list | tuple):
        return [_normalise(v) for v in data]
    return json.loads(json.dumps(data))


def check_compatible(task: RunTask) -> bool:
    """Whether ``task.out`` already holds a run; raise if that run has another config.

    Raises:
        UserError: the folder holds a run with a different config.
    """
    out = Path(task.out)
    partial = (out / "config.toml").is_file() and bool(RunDirectory(out).checkpoint_tags())
    if partial and not _same_config(out, task.config):
        raise UserError(
            f"{out} holds a run with a different config (algorithm settings, preset or "
            "--episodes changed); use another --out for this comparison"
        )
    return partial


#: Columns each protocol file must hold: what every episode writes, and on the training
#: world the behavioural diversity (:mod:`qnm_hw.runs.diversity`).
PROTOCOL_COLUMNS = {"eval": (*EPISODE_COLUMNS, "snd"), "unseen": EPISODE_COLUMNS}


def protocol_evaluated(run_dir: str | Path) -> bool:
    """Whether both protocol evaluation files exist with every column of :data:`PROTOCOL_COLUMNS`.

    A file written before one of them existed (``state_diversity``, ``snd``) is stale: the
    evaluation is redone from the final checkpoint, which gives the same episodes (same seeds)
    with the new columns beside the old ones.
    """
    for key, name in PROTOCOL_FILES.items():
        path = Path(run_dir) / name
        if not path.is_file():
            return False
        header = read_text_regular(path, MAX_CSV_BYTES, "protocol file").partition("\n")[0]
        if not set(PROTOCOL_COLUMNS[key]) <= set(header.split(",")):
            return False
    return True


def evaluate_protocol(run_dir: str | Path, episodes: int) -> None:
    """The protocol's evaluations of a finished run: training world, then unseen worlds.

    The training-world evaluation also measures the behavioural diversity (``snd``).
    """
    evaluate_run(run_dir, episodes=episodes, name=Path(PROTOCOL_FILES["eval"]).stem, diversity=True)
    evaluate_run(
        run_dir,
        episodes=episodes,
        env_options={"world_seed": None},
        name=Path(PROTOCOL_FILES["unseen"]).stem,
    )


#: Where a comparison's robustness evaluation of a run goes (robustness.json/.md/.png).
ROBUSTNESS_DIR = "evaluations/robustness"


def robustness_evaluated(run_dir: str | Path, specs: tuple[str, ...], episodes: int) -> bool:
    """Whether the run's robustness evaluation exists for exactly these SPECs and episodes."""
    path = Path(run_dir) / ROBUSTNESS_DIR / "robustness.json"
    if not specs:
        return True
    if not path.is_file():
        return False
    try:
        saved = loads_json(read_regular(path, MAX_ROBUSTNESS_BYTES, "robustness file"), str(path))
    except FileFormatError:
        return False
    return saved.get("specs") == list(specs) and saved.get("episodes") == episodes


#: Largest robustness.json read back (a condition's episode is ~300 bytes).
MAX_ROBUSTNESS_BYTES = 64 << 20


def evaluate_robustness_of(run_dir: str | Path, specs: tuple[str, ...], episodes: int) -> None:
    """The robustness evaluation of a finished run (:mod:`qnm_hw.evaluation.robustness`)."""
    robustness(run_dir, list(specs), episodes=episodes, out=Path(run_dir) / ROBUSTNESS_DIR)


def run_task(task: RunTask, seed_batch: Member | None = None) -> dict[str, Any]:
    """Run one task to completion (the function every executor calls, in a worker).

    ``seed_batch``: the run is one seed of a :class:`SeedBatchTask` (its training takes its
    updates together with the batch's other seeds; everything else is as alone).

    Returns:
        ``{"algo", "seed", "out", "status", "wall_s", "pid"}``; status is ``reused``,
        ``evaluated`` (trained before; its protocol or robustness evaluation was missing or
        stale), ``resumed`` or ``trained``.

    Raises:
        UserError: the folder holds a run with a different config (choose another ``--out``).
    """
    t0 = time.perf_counter()
    out = Path(task.out)
    config = load_config(preset=None, overrides=task.config)
    base = {"algo": task.algo, "seed": task.seed, "out": task.out, "pid": os.getpid()}
    partial = check_compatible(task)
    finished = partial and is_finished(out, config.train.episodes)
    evaluated = not task.eval_episodes or protocol_evaluated(out)
    robust = robustness_evaluated(out, task.robustness, task.eval_episodes)
    if finished and evaluated and robust:
        return {**base, "status": "reused", "wall_s": time.perf_counter() - t0}
    if not finished:
        train(config, resume=partial, seed_batch=seed_batch)
    if not evaluated:
        evaluate_protocol(out, task.eval_episodes)
    if task.robustness and not (robust and finished):
        evaluate_robustness_of(out, task.robustness, task.eval_episodes)
    status = "evaluated" if finished else "resumed" if partial else "trained"
    return {**base, "status": status, "wall_s": time.perf_counter() - t0}


@dataclass(frozen=True)
class SeedBatchTask:
    """Several seeds of one comparison row trained in one process (``compare --seed-batch``).

    Attributes:
        tasks: The seeds' :class:`RunTask` s, one row (algorithm and settings), in seed order.
    """

    tasks: tuple[RunTask, ...]


def run_seed_batch(batch: SeedBatchTask) -> dict[str, Any]:
    """Every seed of ``batch`` through :func:`run_task`, in lockstep (:mod:`qnm_hw.core.lockstep`).

    Each seed's run is written by the same code, to the same bits, as if it ran alone: only its
    learning updates are taken together with the other seeds'. A seed that fails does not stop
    the others.

    Returns:
        ``{"runs": [...]}``, per seed in order ``{"result": run_task's result}`` or
        ``{"error": "Type: message"}``.
    """
    ends = Lockstep().run([partial(_batch_member, t) for t in batch.tasks])
    return {
        "runs": [
            {"result": end.value} if end.error is None else {"error": error_line(end.error)}
            for end in ends
        ]
    }


def _batch_member(task: RunTask, member: Member) -> dict[str, Any]:
    return run_task(task, seed_batch=member)
