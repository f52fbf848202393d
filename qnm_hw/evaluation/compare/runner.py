"""``qnm-hw compare``: every (algorithm, seed) as a run, then tables, tests, figure and summary.

Read top to bottom: :func:`plan_tasks` resolves and validates every run's config before any
compute is spent; :func:`run_comparison` hands the tasks to an executor
(:mod:`~qnm_hw.evaluation.compare.executors`) and then :func:`analyse`; :func:`analyse` reads the
run directories back (so it can also be rerun on its own over finished runs) and writes::

    DIR/
      runs/<algo>/seed-<k>/       normal run directories (resumable, locked, checkpointed)
      tables/<metric>.csv         per algorithm: n, mean, IQM, their 95% bootstrap CIs, std
      compare.json                every number: per-run values, summaries, tests
      compare.png, compare.pdf    the comparative figure, one panel per metric (300-dpi PNG, PDF)
      compare.md                  what the data says, losses of the reference included

Run k of every algorithm has master seed k, hence the same training and evaluation
environment seeds (:func:`qnm_hw.runs.driver.episode_seed`): runs with the same k are matched pairs
for the Wilcoxon tests. Every algorithm gets the same episode budget (``[train] episodes``).
The reference rows ``random`` and ``prior`` are always added.
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from qnm_hw.algorithms.base import SeedBatched
from qnm_hw.algorithms.registry import algorithm_names, is_algorithm_name, load_algorithm
from qnm_hw.core.atomic import (
    check_output_path,
    read_regular,
    read_text_regular,
    write_bytes_atomic,
    write_json_atomic,
)
from qnm_hw.core.config import load_config
from qnm_hw.core.errors import UserError
from qnm_hw.core.parsing import loads_json_lines
from qnm_hw.core.provenance import library_versions, source_commit
from qnm_hw.evaluation.compare import robustness as robustness_family
from qnm_hw.evaluation.compare.executors import EXECUTORS, Outcome, make_executor
from qnm_hw.evaluation.compare.figure import comparison_figure
from qnm_hw.evaluation.compare.statistics import holm, summarize, wilcoxon_paired
from qnm_hw.evaluation.compare.tasks import (
    PROTOCOL_EPISODES,
    PROTOCOL_FILES,
    RunTask,
    SeedBatchTask,
    check_compatible,
    run_seed_batch,
    run_task,
)
from qnm_hw.evaluation.plots import MAX_CSV_BYTES
from qnm_hw.evaluation.robustness import parse_spec
from qnm_hw.hybrid import ablation_overrides
from qnm_hw.metrics.information import entropy_reduction_rate
from qnm_hw.runs.directory import folder_lock
from qnm_hw.runs.driver import check_settings, read_provenance, with_settings

REFERENCE_ROWS = ("random", "prior")
MAX_SEEDS = 1000


@dataclass(frozen=True)
class Metric:
    """One compared quantity.

    Attributes:
        key: Name in tables and JSON.
        label: Axis/table label.
        source: ``eval`` (mean over the protocol's evaluation episodes on the training world),
            ``unseen`` (the same on unseen worlds, ``world_seed=None``), or ``curve`` (the
            relative fall of the column from the first to the last greedy evaluation during
            training, so exploration is equal, zero, at both ends).
        column: Column of the evaluation CSVs it is read from.
        higher_is_better: Direction used when saying who wins.
        log_axis: Drawn on a log axis: positive values spanning orders of magnitude
            between algorithms (a small MLP's 0.1 ms beside the hybrid's 15 ms).
    """

    key: str
    label: str
    source: str
    column: str
    higher_is_better: bool
    log_axis: bool = False


METRICS: tuple[Metric, ...] = (
    Metric("return", "evaluation return", "eval", "return", True),
    Metric("coverage", "coverage (fraction)", "eval", "coverage", True),
    Metric("violation_rate", "violation rate (per agent-step)", "eval", "violation_rate", False),
    Metric("return_unseen", "evaluation return, unseen worlds", "unseen", "return", True),
    Metric(
        "violation_rate_unseen",
        "violation rate, unseen worlds",
        "unseen",
        "violation_rate",
        False,
    ),
    Metric(
        "snd",
        "behavioural diversity (SND: excess disagreement on the same observations)",
        "eval",
        "snd",
        True,
    ),
    Metric(
        "entropy_reduction",
        "action-entropy reduction, greedy evaluations",
        "curve",
        "action_entropy",
        True,
    ),
    Metric(
        "energy_per_decision_j",
        "energy per decision (J, modelled)",
        "eval",
        "energy_per_decision_j",
        False,
        log_axis=True,
    ),
    Metric(
        "latency_ms", "decision latency (ms)", "eval", "decision_latency_ms", False, log_axis=True
    ),
)


class RunsFailed(UserError):
    """Some runs of a comparison failed (the others are kept; rerunning reuses them)."""

    exit_code = 1


# -- planning ---------------------------------------------------------------------------------
def split_variant(row: str) -> tuple[str, list[str]]:
    """A comparison row ``ALGO`` or ``ALGO~ABLATION[+ABLATION...]`` -> (algo, ablations).

    ``hybrid~fusion+guard`` is the hybrid with fusion and the guard removed
    (:data:`qnm_hw.hybrid.config.ABLATIONS`); its runs live under ``runs/hybrid~fusion+guard/``.
    """
    algo, _, rest = row.partition("~")
    return algo, [a for a in rest.split("+") if a]


def parse_algos(text: str, ablate: str | None = None) -> list[str]:
    """``"hybrid,qmix"`` -> ``["hybrid", "qmix"]``, checked against the registered algorithms.

    Args:
        text: Comma-separated rows: algorithm names or ablation variants (``hybrid~fusion``).
        ablate: Comma-separated ablations; each adds the row ``hybrid~NAME``.

    Raises:
        UserError: an empty list or an unknown name (the message lists the known ones).
    """
    names = [a.strip() for a in text.split(",") if a.strip()]
    names += [f"hybrid~{a.strip()}" for a in (ablate or "").split(",") if a.strip()]
    if not names:
        raise UserError("--algos is empty; give a comma-separated list such as hybrid,qmix,vdn")
    known = algorithm_names()
    for row in names:
        ablation_overrides(split_variant(row)[1])  # an unknown ablation is a ConfigError
    unknown = [a for a in names if not is_algorithm_name(split_variant(a)[0])]
    if unknown:
        raise UserError(
            f"unknown algorithm(s) in --algos: {', '.join(unknown)}; choose from {', '.join(known)}"
            " (each also as NAME+shield)"
        )
    for row in names:  # hybrid+shield: the hybrid shields itself, and the error says so
        load_algorithm(split_variant(row)[0])
    return list(dict.fromkeys(names))


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def plan_tasks(
    algos: list[str],
    seeds: int,
    out: str | Path,
    *,
    preset: str | None = "demo",
    episodes: int | None = None,
    overrides: dict[str, Any] | None = None,
    config_file: str | Path | None = None,
    eval_episodes: int = PROTOCOL_EPISODES,
    first_seed: int = 0,
    robustness: list[str] | tuple[str, ...] = (),
) -> list[RunTask]:
    """Every (algorithm, seed) run of the comparison, with its validated config.

    Args:
        algos: Algorithms to compare (the reference rows are appended).
        seeds: Runs per algorithm; run k has master seed k, k from ``first_seed``.
        out: Comparison folder.
        preset: ``demo`` or ``paper``.
        episodes: Training episodes of every run (default: the preset's).
        overrides: Further config table applied to every run (e.g. a small env in tests).
        config_file: A run-config TOML applied to every run (below ``overrides``).
        eval_episodes: Episodes of each protocol evaluation of every run.
        first_seed: The first master seed (a protocol's reported seeds need not start at 0).
        robustness: ``--perturb`` SPECs evaluated on every run's final policy (the opt-in
            robustness family; :mod:`~qnm_hw.evaluation.compare.robustness`).

    Raises:
        UserError: bad seeds, a bad SPEC or any config error, before anything runs.
    """
    for spec in robustness:
        parse_spec(spec)
    if not 1 <= seeds <= MAX_SEEDS:
        raise UserError(f"--seeds must be between 1 and {MAX_SEEDS}, got {seeds}")
    if not 0 <= first_seed <= 2**31:
        raise UserError(f"--first-seed must be between 0 and 2^31, got {first_seed}")
    rows = list(dict.fromkeys([*algos, *REFERENCE_ROWS]))
    tasks = []
    for row in rows:
        algo, ablations = split_variant(row)
        for k in range(first_seed, first_seed + seeds):
            run_dir = Path(out) / "runs" / row / f"seed-{k}"
            data = _merge(overrides or {}, ablation_overrides(ablations))
            data = _merge(data, {"algo": algo, "seed": k, "out": str(run_dir)})
            if episodes is not None:
                data = _merge(data, {"train": {"episodes": episodes}})
            config = load_config(preset, config_file, overrides=data)
            check_settings(config)  # what train refuses, refused before any run starts
            # As train() will save it: with the algorithm's resolved settings, so a rerun matches.
            config = with_settings(config)
            dump = config.model_dump(mode="json")
            tasks.append(RunTask(row, k, str(run_dir), dump, eval_episodes, tuple(robustness)))
    return tasks


# -- running ----------------------------------------------------------------------------------
def _run_all(
    ex: Any,
    task_fn: Callable[[RunTask], dict[str, Any]],
    tasks: list[RunTask],
    out: str | Path,
    on_result: Callable[[Outcome], None] | None,
    seed_batch: int = 1,
) -> list[Outcome]:
    """Every task through the executor, each finished run logged as it ends; raise if any failed.

    ``seed_batch`` > 1: the seeds of each row that batches run ``seed_batch`` to a process
    (:func:`seed_batches`); each seed still gets its own outcome, logged as its batch ends.
    """
    log = ResultsLog(Path(out) / RESULTS_FILE)

    def finished(o: Outcome) -> None:
        if o.result is not None:
            log.append(run_record(o, out))
        if on_result is not None:
            on_result(o)

    def unit_finished(o: Outcome) -> None:
        for each in seed_outcomes(o):
            finished(each)

    units = seed_batches(tasks, seed_batch)
    done = ex.map(partial(run_unit, task_fn), units, unit_finished)
    outcomes = [each for o in done for each in seed_outcomes(o)]
    failed = [o for o in outcomes if o.error is not None]
    if failed:
        names = "; ".join(f"{o.task.algo} seed {o.task.seed}: {o.error}" for o in failed[:5])
        raise RunsFailed(
            f"{len(failed)} of {len(tasks)} runs failed ({names}); fix the cause and rerun the "
            "same command (finished runs are reused, interrupted ones resume)"
        )
    return outcomes


# -- seed batches (--seed-batch) ----------------------------------------------------------------
def check_seed_batch(seed_batch: int) -> None:
    """``--seed-batch`` is a positive integer (raises UserError)."""
    if isinstance(seed_batch, bool) or not isinstance(seed_batch, int) or seed_batch < 1:
        raise UserError(
            f"--seed-batch must be a positive integer (seeds of a row trained together in one "
            f"process; 1: one seed per process), got {seed_batch!r}"
        )


def batches_seeds(row: str) -> bool:
    """Whether comparison row ``row``'s runs can train as a seed batch.

    They can when its learner is :class:`~qnm_hw.algorithms.base.SeedBatched`.
    """
    return issubclass(load_algorithm(split_variant(row)[0]), SeedBatched)


def unbatched_rows(rows: Iterable[str]) -> list[str]:
    """The rows of ``rows`` that train one seed per process whatever ``--seed-batch`` says."""
    return [row for row in dict.fromkeys(rows) if not batches_seeds(row)]


def seed_batches(tasks: list[RunTask], size: int) -> list[RunTask | SeedBatchTask]:
    """The units the executor runs: each batching row's seeds ``size`` at a time, in order.

    A row that does not batch, or a last batch of one seed, runs as plain tasks.
    """
    units: list[RunTask | SeedBatchTask] = []
    rows = list(dict.fromkeys(t.algo for t in tasks))
    for row in rows:
        mine = [t for t in tasks if t.algo == row]
        if size == 1 or not batches_seeds(row):
            units.extend(mine)
            continue
        for i in range(0, len(mine), size):
            chunk = tuple(mine[i : i + size])
            units.append(SeedBatchTask(chunk) if len(chunk) > 1 else chunk[0])
    return units


def run_unit(task_fn: Callable[[RunTask], dict[str, Any]], unit: RunTask | SeedBatchTask) -> Any:
    """The executor's function over units.

    A seed batch runs through :func:`run_seed_batch`, a task through ``task_fn``.
    """
    return run_seed_batch(unit) if isinstance(unit, SeedBatchTask) else task_fn(unit)


def seed_outcomes(o: Outcome) -> list[Outcome]:
    """The outcome of each seed of a unit's outcome (a task's is its own)."""
    if not isinstance(o.task, SeedBatchTask):
        return [o]
    if o.result is None:  # the batch's process died more often than retried
        return [Outcome(t, error=o.error, attempts=o.attempts) for t in o.task.tasks]
    return [
        Outcome(t, result=r.get("result"), error=r.get("error"), attempts=o.attempts)
        for t, r in zip(o.task.tasks, o.result["runs"], strict=True)
    ]


def run_comparison(
    algos: list[str],
    seeds: int,
    out: str | Path,
    *,
    preset: str | None = "demo",
    episodes: int | None = None,
    executor: str = "local",
    jobs: int | None = None,
    overrides: dict[str, Any] | None = None,
    on_result: Callable[[Outcome], None] | None = None,
    task_fn: Callable[[RunTask], dict[str, Any]] = run_task,
    on_plan: Callable[[list[RunTask]], None] | None = None,
    config_file: str | Path | None = None,
    eval_episodes: int = PROTOCOL_EPISODES,
    ray_address: str | None = None,
    first_seed: int = 0,
    robustness: list[str] | tuple[str, ...] = (),
    seed_batch: int = 1,
) -> dict[str, Any]:
    """Run (or reuse) every run of the comparison, then :func:`analyse` it.

    Each finished run is appended to ``DIR/results.jsonl`` as it ends (the whole file is
    rewritten atomically, so a kill leaves the previous or the new version, never half a
    line); a rerun after a kill reuses finished runs, resumes interrupted ones from their
    newest verified checkpoint, and appends their outcomes again with status ``reused`` or
    ``resumed``.

    Args:
        algos: Algorithms; the first of them is the reference of the paired tests unless
            ``hybrid`` is among them.
        seeds: Runs per algorithm.
        out: Comparison folder.
        preset: ``demo`` or ``paper``.
        episodes: Training episodes of every run.
        executor: ``local``, ``ray`` or ``sequential``.
        jobs: Parallel runs (default: the number of cores).
        overrides: Config table applied to every run.
        on_result: Called as each run finishes.
        task_fn: The worker function (tests wrap :func:`run_task`).
        on_plan: Called with every run's task once they are checked, before the first runs
            (the command line sizes its overall progress bar with it).
        config_file: Run-config TOML applied to every run.
        eval_episodes: Episodes of each protocol evaluation (training world, unseen worlds).
        ray_address: ``--executor ray`` only: an existing cluster to connect to.
        first_seed: The first master seed (seeds ``first_seed .. first_seed + seeds - 1``).
        robustness: ``--robustness`` SPECs, evaluated on every run (the robustness family).
        seed_batch: Seeds of a row trained together in one process (:func:`seed_batches`;
            rows whose learner does not batch, :func:`unbatched_rows`, run one per process);
            every run's files are those of the same run alone.

    Returns:
        The comparison's numbers (also written to ``compare.json``).

    Raises:
        UserError: bad input (before anything runs).
        RunsFailed: some runs failed; the message names them.
    """
    if executor not in EXECUTORS:
        raise UserError(f"unknown executor {executor!r}; choose one of local, ray, sequential")
    check_output_path(out, folder=True, what="comparison folder")
    check_seed_batch(seed_batch)
    plan = {"preset": preset, "episodes": episodes, "overrides": overrides}
    plan.update(config_file=config_file, eval_episodes=eval_episodes, first_seed=first_seed)
    tasks = plan_tasks(algos, seeds, out, robustness=robustness, **plan)
    ex = make_executor(executor, jobs, ray_address=ray_address)
    for task in tasks:  # a folder holding other runs is refused before anything runs
        check_compatible(task)
    if on_plan is not None:
        on_plan(tasks)
    with folder_lock(Path(out), "comparison folder"):  # one writer of results.jsonl, tables
        outcomes = _run_all(ex, task_fn, tasks, out, on_result, seed_batch)
        rows = list(dict.fromkeys([*algos, *REFERENCE_ROWS]))
        reference = "hybrid" if "hybrid" in algos else algos[0]
        runs = [run_record(o, out) for o in outcomes if o.result is not None]
        more = {"first_seed": first_seed, "robustness": bool(robustness)}
        return analyse(out, rows, seeds, reference=reference, runs=runs, **more)


#: The comparison's log of finished runs, one JSON object a line, in the order they ended.
RESULTS_FILE = "results.jsonl"


def run_record(o: Outcome, out: str | Path) -> dict[str, Any]:
    """What the comparison keeps of a finished run: no process id, paths relative to ``out``."""
    r = dict(o.result or {})
    r.pop("pid", None)
    try:
        r["out"] = Path(r["out"]).resolve().relative_to(Path(out).resolve()).as_posix()
    except (KeyError, ValueError):
        r["out"] = Path(str(r.get("out", ""))).name
    return {**r, "attempts": o.attempts}


#: Largest comparison log read (a record is ~1 KB).
MAX_RESULTS_BYTES = 64 << 20


class ResultsLog:
    """``results.jsonl``: records appended by rewriting the file atomically."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def read(self) -> list[dict[str, Any]]:
        """The records so far ([] when there is no file), read bounded.

        A torn last line (a copy cut short, a disk that lost the tail) is dropped: its run is
        logged again when it is reused. Any other line that is not a JSON record is refused.
        """
        if not os.path.lexists(self.path):
            return []
        raw = read_regular(self.path, MAX_RESULTS_BYTES, "comparison log")
        return loads_json_lines(raw, f"comparison log {self.path}")

    def append(self, record: dict[str, Any]) -> None:
        """Add one record: the whole log rewritten from its parsed records, atomically.

        Rewritten, not concatenated: a torn last line is repaired (dropped), never glued to
        the new record.
        """
        records = [*self.read(), _json_safe(record)]
        text = "".join(json.dumps(r, sort_keys=True) + "\n" for r in records)
        write_bytes_atomic(self.path, text.encode("utf-8"))


# -- reading runs back ------------------------------------------------------------------------
def read_rows(path: Path) -> list[dict[str, str]]:
    """A run's metrics CSV as string rows, read bounded (a missing file is a UserError)."""
    if not path.is_file():
        raise UserError(f"{path} is missing; rerun the comparison to finish that run")
    text = read_text_regular(path, MAX_CSV_BYTES, "metrics file")
    return list(csv.DictReader(io.StringIO(text, newline="")))


def as_float(value: str | None) -> float:
    """A CSV cell as a float; empty or unparsable is NaN."""
    try:
        return float(value) if value not in (None, "") else float("nan")
    except ValueError:
        return float("nan")


def _mean_of(rows: list[dict[str, str]], column: str) -> float:
    vals = np.array([as_float(r.get(column)) for r in rows])
    return float(vals.mean()) if len(vals) and np.isfinite(vals).all() else float("nan")


def _greedy_curve(evals: list[dict[str, str]], column: str) -> float:
    """(first - last) / first of the per-evaluation means of ``column`` (0 if undefined)."""
    points: dict[int, list[float]] = {}
    for r in evals:
        points.setdefault(int(as_float(r["after_episode"])), []).append(as_float(r.get(column)))
    curve = [float(np.mean(points[k])) for k in sorted(points)]
    return entropy_reduction_rate(curve)


def run_metrics(run_dir: str | Path) -> dict[str, float]:
    """The compared metrics of one finished run (NaN where the algorithm has no such value).

    ``eval`` and ``unseen`` metrics are means over the protocol's evaluation episodes
    (:data:`PROTOCOL_FILES`); a run without them (evaluated before the protocol existed) falls
    back to its final in-training evaluation for ``eval`` and has no ``unseen`` values.
    """
    run_dir = Path(run_dir)
    evals = read_rows(run_dir / "eval.csv")
    last = max(int(as_float(r["after_episode"])) for r in evals)
    rows = {"eval": [r for r in evals if int(as_float(r["after_episode"])) == last], "unseen": []}
    for source, name in PROTOCOL_FILES.items():
        if (run_dir / name).is_file():
            rows[source] = read_rows(run_dir / name)
    out: dict[str, float] = {}
    for m in METRICS:
        if m.source == "curve":
            out[m.key] = _greedy_curve(evals, m.column)
        else:
            out[m.key] = _mean_of(rows[m.source], m.column)
    return out


def collect(
    out: str | Path, algos: list[str], seeds: int, first_seed: int = 0
) -> dict[str, dict[str, np.ndarray]]:
    """``values[algo][metric]``: one value per seed (index k = seed k)."""
    values: dict[str, dict[str, np.ndarray]] = {}
    for algo in algos:
        per_seed = [
            run_metrics(Path(out) / "runs" / algo / f"seed-{k}")
            for k in range(first_seed, first_seed + seeds)
        ]
        values[algo] = {m.key: np.array([r[m.key] for r in per_seed]) for m in METRICS}
    return values


# -- analysis ---------------------------------------------------------------------------------
def analyse(
    out: str | Path,
    algos: list[str],
    seeds: int,
    *,
    reference: str,
    runs: list[dict[str, Any]] | None = None,
    bootstrap_reps: int = 2000,
    bootstrap_seed: int = 0,
    first_seed: int = 0,
    robustness: bool = False,
) -> dict[str, Any]:
    """Tables, paired tests, figure, JSON and summary of finished runs.

    Args:
        out: Comparison folder (its ``runs/`` are read).
        algos: Rows of the comparison.
        seeds: Runs per algorithm.
        reference: The algorithm tested against every other row (the hybrid).
        runs: Per-run execution records to keep in the JSON.
        bootstrap_reps: Bootstrap resamples per interval.
        bootstrap_seed: Seed of the bootstrap (so the CIs are reproducible).
        first_seed: The first run's master seed (runs ``first_seed .. + seeds - 1``).
        robustness: Also the robustness family (``compare --robustness``), Holm apart.
    """
    out = Path(out)
    values = collect(out, algos, seeds, first_seed)
    summaries: dict[str, dict[str, Any]] = {}
    for m in METRICS:
        summaries[m.key] = {}
        for algo in algos:
            s = summarize(values[algo][m.key], reps=bootstrap_reps, seed=bootstrap_seed)
            summaries[m.key][algo] = None if s is None else s.to_dict()
    tests = paired_tests(values, algos, reference)
    family = sum(t is not None for per in tests.values() for t in per.values())
    result = {
        "algos": algos,
        "reference": reference,
        "seeds": seeds,
        "first_seed": first_seed,
        "metrics": [
            {
                "key": m.key,
                "label": m.label,
                "higher_is_better": m.higher_is_better,
                "log_axis": m.log_axis,
            }
            for m in METRICS
        ],
        "values": {a: {k: v.tolist() for k, v in d.items()} for a, d in values.items()},
        "summaries": summaries,
        "tests": tests,
        "correction": {
            "method": "Holm-Bonferroni",
            "family": "every paired test reported (all metrics x all rows)",
            "tests": family,
        },
        "evaluation": {
            "episodes": "protocol: evaluation seeds disjoint from training, training world "
            "and unseen worlds (world_seed=None)",
        },
        "bootstrap": {
            "reps": bootstrap_reps,
            "seed": bootstrap_seed,
            "confidence": 0.95,
            "method": "stratified percentile bootstrap over runs (rliable)",
        },
        "runs": runs or [],
        "provenance": comparison_provenance(out, algos, range(first_seed, first_seed + seeds)),
    }
    if robustness:
        k = range(first_seed, first_seed + seeds)
        rob = {"reps": bootstrap_reps, "seed": bootstrap_seed}
        result["robustness"] = robustness_family.write_family(out, algos, k, reference, **rob)
    for m in METRICS:
        write_bytes_atomic(out / "tables" / f"{m.key}.csv", _table_csv(m, algos, summaries))
    write_json_atomic(out / "compare.json", _json_safe(result))
    comparison_figure(result, out / "compare.png")
    write_bytes_atomic(out / "compare.md", summary_markdown(result).encode("utf-8"))
    return result


def comparison_provenance(
    out: str | Path, algos: list[str], seeds: Iterable[int]
) -> dict[str, Any]:
    """The analysis's commit and library versions; per row, the commits its runs were made on.

    A row is ``other_commit`` when any of its runs was trained or resumed on a commit other than
    the analysis's, or has no ``provenance.json`` (trained before runs recorded one).
    """
    here = source_commit()
    rows: dict[str, Any] = {}
    for row in algos:
        recs = [read_provenance(Path(out) / "runs" / row / f"seed-{k}") for k in seeds]
        done = [r for r in recs if r is not None]
        trained = sorted({r["sessions"][0]["commit"] or "unknown" for r in done})
        resumed = sorted({s["commit"] or "unknown" for r in done for s in r["sessions"][1:]})
        missing = len(recs) - len(done)
        rows[row] = {
            "trained_on": trained,
            "resumed_on": resumed,
            "runs_without_provenance": missing,
            "shielded": sorted({bool(r["shielded"]) for r in done}),
            "other_commit": bool(missing) or any(c != here["commit"] for c in trained + resumed),
        }
    return {"analysis": {**here, "library_versions": library_versions()}, "rows": rows}


def _provenance_lines(result: dict[str, Any]) -> list[str]:
    """``compare.md``'s provenance: the analysis commit, and every row made on another."""
    prov = result.get("provenance")
    if not prov:
        return []
    here = prov["analysis"]
    lines = ["## Provenance", "", f"Analysis at commit {here['commit'] or 'unknown'}"]
    lines[-1] += " (tracked files modified)." if here["commit_dirty"] else "."
    flagged = {row: p for row, p in prov["rows"].items() if p["other_commit"]}
    for row, p in flagged.items():
        shas = ", ".join(c[:7] for c in p["trained_on"] + p["resumed_on"]) or "none recorded"
        gap = p["runs_without_provenance"]
        lines.append(
            f"- **{row}** (other commit: {shas}" + (f"; {gap} runs unrecorded)" if gap else ")")
        )
    if not flagged:
        lines.append("Every row's runs were trained on this commit.")
    return [*lines, ""]


def paired_tests(
    values: dict[str, dict[str, np.ndarray]], algos: list[str], reference: str
) -> dict[str, dict[str, Any]]:
    """Wilcoxon tests of ``reference`` against every row on every metric, Holm over them all.

    The correction's family is every test reported (all metrics times all rows), so each
    ``p_holm`` is adjusted for everything the comparison says, not only its metric's tests.
    """
    tests: dict[str, dict[str, Any]] = {}
    for m in METRICS:
        tests[m.key] = {}
        for algo in algos:
            if algo == reference:
                continue
            x, y = values[reference][m.key], values[algo][m.key]
            ok = np.isfinite(x).any() and np.isfinite(y).any()
            tests[m.key][algo] = wilcoxon_paired(x, y).to_dict() if ok else None
    present = [(k, a) for k, per in tests.items() for a, t in per.items() if t is not None]
    adjusted = holm([tests[k][a]["p_value"] for k, a in present])
    for (k, a), p in zip(present, adjusted, strict=True):
        tests[k][a]["p_holm"] = p
    return tests


def _json_safe(obj: Any) -> Any:
    """NaN/inf (an algorithm without that quantity) -> null, so the JSON is standard."""
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def _table_csv(m: Metric, algos: list[str], summaries: dict[str, Any]) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(
        [
            "algo",
            "n",
            "mean",
            "mean_ci_low",
            "mean_ci_high",
            "iqm",
            "iqm_ci_low",
            "iqm_ci_high",
            "std",
        ]
    )
    for algo in algos:
        s = summaries[m.key][algo]
        if s is None:
            w.writerow([algo, 0, "", "", "", "", "", "", ""])
            continue
        w.writerow(
            [
                algo,
                s["n"],
                repr(s["mean"]),
                repr(s["mean_ci"][0]),
                repr(s["mean_ci"][1]),
                repr(s["iqm"]),
                repr(s["iqm_ci"][0]),
                repr(s["iqm_ci"][1]),
                repr(s["std"]),
            ]
        )
    return buf.getvalue().encode("utf-8")


def _fmt(v: float) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.4g}"


def _metric_tables(result: dict[str, Any], key: str, m: dict[str, Any]) -> list[str]:
    """One metric's summary table and its paired-test table (Markdown lines)."""
    ref, algos = result["reference"], result["algos"]
    lines: list[str] = []
    lines += [
        f"### {m['label']}",
        "",
        "| algorithm | n | mean [95% CI] | IQM [95% CI] |",
        "| --- | --- | --- | --- |",
    ]
    for algo in algos:
        s = result["summaries"][key][algo]
        if s is None:
            lines.append(f"| {algo} | 0 | n/a | n/a |")
            continue
        lines.append(
            f"| {algo} | {s['n']} | {_fmt(s['mean'])} [{_fmt(s['mean_ci'][0])}, "
            f"{_fmt(s['mean_ci'][1])}] | {_fmt(s['iqm'])} [{_fmt(s['iqm_ci'][0])}, "
            f"{_fmt(s['iqm_ci'][1])}] |"
        )
    lines += [
        "",
        f"Paired Wilcoxon signed-rank tests, {ref} vs each row:",
        "",
        "| vs | n | W | p | p (Holm) | rank-biserial r | median diff |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for algo, t in result["tests"][key].items():
        if t is None:
            lines.append(f"| {algo} | - | - | n/a | n/a | n/a | n/a |")
            continue
        lines.append(
            f"| {algo} | {t['n']} | {t['statistic']:.4g} | {t['p_value']:.3g} | "
            f"{t['p_holm']:.3g} | {t['rank_biserial']:+.2f} | {_fmt(t['median_difference'])} |"
        )
    lines.append("")
    return lines


def summary_markdown(result: dict[str, Any]) -> str:
    """``compare.md``: per-metric tables, the paired tests, and what they say (losses first)."""
    ref, algos, seeds = result["reference"], result["algos"], result["seeds"]
    metrics = {m["key"]: m for m in result["metrics"]}
    lines = [
        f"# Comparison: {ref} against {', '.join(a for a in algos if a != ref)}",
        "",
        f"{seeds} runs per algorithm; run k of every algorithm uses master seed k (the same "
        "training and evaluation environments), so runs with equal k are paired. Values are "
        "means over the evaluation protocol's greedy episodes of the final policy, on "
        "evaluation seeds disjoint from training, in the training world and (the rows marked "
        "unseen) on unseen worlds, a new forest per episode; the entropy reduction is "
        "(H_first - H_last) / H_first of the action entropy of the first and last greedy "
        "evaluations during training (equal exploration, none, at both ends). IQM = "
        "interquartile mean; [low, high] = 95% stratified bootstrap CI (rliable). Energy is "
        "modelled at 45 nm (qnm_hw.hardware.neuromorphic.energy), not measured; latency is "
        "the wall time of one decision of all agents on this machine.",
        "",
    ]
    wins, losses, ties = [], [], []
    for key, m in metrics.items():
        better = "higher" if m["higher_is_better"] else "lower"
        for algo, t in result["tests"][key].items():
            if t is None:
                continue
            a, b = result["summaries"][key][ref], result["summaries"][key][algo]
            diff = a["iqm"] - b["iqm"]
            ref_better = diff > 0 if m["higher_is_better"] else diff < 0
            text = (
                f"{m['label']} vs {algo}: IQM {_fmt(a['iqm'])} vs {_fmt(b['iqm'])} "
                f"({better} is better; Wilcoxon p = {t['p_value']:.3g}, Holm {t['p_holm']:.3g}, "
                f"rank-biserial r = {t['rank_biserial']:+.2f})"
            )
            if t["p_holm"] >= 0.05 or diff == 0:
                ties.append(text)
            elif ref_better:
                wins.append(text)
            else:
                losses.append(text)
    lines += ["## What the data says", ""]
    n_tests = result["correction"]["tests"]
    lines += [
        f"Significance is Holm-adjusted over the whole family of {n_tests} paired tests "
        "reported here (every metric against every row); every p below is given raw and "
        "adjusted.",
        "",
    ]
    lines += [f"**Where {ref} loses** (Holm-adjusted p < 0.05):", ""]
    lines += [f"- {t}" for t in losses] or ["- nowhere at this sample size."]
    lines += ["", f"**Where {ref} wins** (Holm-adjusted p < 0.05):", ""]
    lines += [f"- {t}" for t in wins] or ["- nowhere at this sample size."]
    lines += ["", "**No significant difference** (Holm-adjusted p >= 0.05):", ""]
    lines += [f"- {t}" for t in ties] or ["- none."]
    if seeds < 6:
        lines += [
            "",
            f"With {seeds} pairs the two-sided Wilcoxon test cannot reach p < 0.05 "
            "(its smallest p-value is 2 / 2^n); use --seeds 10 as the paper does.",
        ]
    lines += ["", *_provenance_lines(result), "## Tables", ""]
    for key, m in metrics.items():
        lines += _metric_tables(result, key, m)
    lines += ["![comparison](compare.png)", ""]
    if "robustness" in result:
        lines += robustness_family.markdown(result["robustness"], ref)
    return "\n".join(lines)
