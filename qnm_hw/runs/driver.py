"""The main job: train an algorithm on ``forest_uav_v0``, evaluate it, and keep everything.

Read top to bottom: :func:`run_episode` is one episode of any algorithm; :func:`train` is the
loop over episodes with evaluation every ``eval_every`` episodes and a verified checkpoint
after every episode; :func:`resume` continues a killed run from its last checkpoint and ends
identical to an uninterrupted run (same ``metrics.csv`` apart from the wall-clock columns
``*_time_s`` and ``*_latency_ms``, same final weights).

Determinism: episode ``k`` of a run with seed ``s`` resets the environment with a seed
derived from ``(s, k)``; every random draw of an algorithm comes from generators whose
state is checkpointed.
"""

from __future__ import annotations

import json
import os
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from qnm_hw.algorithms.base import (
    SHIELD_SUFFIX,
    ActResult,
    Algorithm,
    EnvSpec,
    Policy,
    SeedBatched,
    Transition,
)
from qnm_hw.algorithms.registry import load_algorithm
from qnm_hw.core.atomic import check_name, check_output_path, write_json_atomic, write_npz_atomic
from qnm_hw.core.checkpoint import Checkpoint
from qnm_hw.core.config import (
    RunConfig,
    load_config,
    merge_tables,
    read_config_file,
    save_config,
)
from qnm_hw.core.errors import ConfigError, FileFormatError, UserError
from qnm_hw.core.lockstep import Member
from qnm_hw.core.provenance import run_provenance
from qnm_hw.core.registry import check_backend
from qnm_hw.core.threads import limit_threads
from qnm_hw.env import forest_uav_v0
from qnm_hw.env.config import ForestConfig
from qnm_hw.hybrid import SAFETY_OFF, ablation_overrides, check_decision_ablations
from qnm_hw.metrics import information as info
from qnm_hw.runs.directory import RunDirectory
from qnm_hw.runs.diversity import DiversityProbe
from qnm_hw.runs.hardware import hardware_provenance
from qnm_hw.runs.tensorboard import ScalarLog, check_available

_TRAIN, _EVAL = 0, 1


def episode_seed(master: int, episode: int, evaluation: bool = False) -> int:
    """Environment seed of an episode: a hash of (master seed, phase, episode)."""
    ss = np.random.SeedSequence([master, _EVAL if evaluation else _TRAIN, episode])
    return int(ss.generate_state(1, np.uint32)[0])


def make_env(config: RunConfig, **extra: Any) -> Any:
    """The configured ``forest_uav_v0`` parallel environment."""
    e = config.env
    return forest_uav_v0.parallel_env(
        size=tuple(e.size),
        n_agents=e.n_agents,
        max_cycles=e.max_cycles,
        sensor_radius=e.sensor_radius,
        **{**e.options, **extra},
    )


def env_spec(env: Any) -> EnvSpec:
    """What an algorithm needs to know about an environment."""
    agents = tuple(env.possible_agents)
    a0 = agents[0]
    cfg = env.unwrapped.config
    return EnvSpec(
        n_agents=len(agents),
        obs_dim=int(env.observation_space(a0).shape[0]),
        state_dim=int(env.state_space.shape[0]),
        n_actions=int(env.action_space(a0).n),
        agents=agents,
        sensor_radius=int(cfg.sensor_radius),
        v_max=int(cfg.v_max),
        v_safe=int(cfg.v_safe),
    )


def with_run_dir(config: RunConfig) -> RunConfig:
    """``config`` with its run directory set: its own ``out``, else a fresh name.

    The fresh name says what ran and when, ``runs/ALGO-QUANTUM-NEURO-sSEED-YYYYmmddTHHMMSSZ``
    (UTC), so runs with other settings, or the same settings later, never collide.
    """
    if config.out is not None:
        return config
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    quantum, neuro = Path(config.quantum.backend).stem, Path(config.neuro.backend).stem
    name = f"{config.algo}-{quantum}-{neuro}-s{config.seed}-{stamp}"
    check_name(name, "run name (from the algorithm and backend names; or choose --out)")
    return config.model_copy(update={"out": str(Path("runs") / name)})


def check_start(
    config: RunConfig,
    *,
    resume: bool = False,
    replace: bool = False,
    checkpoint: str | None = None,
    restart: bool = False,
) -> None:
    """Everything that can be checked before a run writes anything (raises UserError).

    Args:
        config: The resolved run config.
        resume: Continue the run in ``config.out``: it must have a checkpoint that verifies,
            or none at all (killed before its first one).
        replace: Start afresh in ``config.out`` even if it holds a run.
        checkpoint: With ``resume``, the checkpoint tag to continue from.
        restart: With ``resume``: the run's checkpoints will be discarded (train from 0).
    """
    check_output_path(with_run_dir(config).out, folder=True, what="run folder")
    preflight(config)
    if config.train.tensorboard:
        check_available()
    rd = RunDirectory(with_run_dir(config).out)
    if rd.path.exists() and not rd.path.is_dir():
        raise UserError(f"--out {rd.path} is a file, not a folder; choose a folder for the run")
    if restart and checkpoint is not None:
        raise UserError("--restart trains from episode 0; it cannot start from --checkpoint")
    if checkpoint is not None:
        rd.check_tag(checkpoint)
    if not resume and not replace and rd.checkpoint_tags():
        raise UserError(
            f"{rd.path} already holds a run; continue it with `qnm-hw resume --run {rd.path}`, "
            "start it afresh with --replace, or choose another --out"
        )
    if resume and not restart and checkpoint is None:
        problem = rd.unverifiable()
        if problem is not None:
            raise _cannot_resume(rd, problem)


def _cannot_resume(rd: RunDirectory, problem: str) -> UserError:
    return UserError(
        f"{rd.path}: {problem}; nothing was changed. `qnm-hw resume --run {rd.path} --restart` "
        "discards them and trains again from episode 0"
    )


def restore_checkpoint(algo: Algorithm, rd: RunDirectory, tag: str, ckpt: Any) -> dict[str, Any]:
    """Restore ``algo`` from a verified checkpoint; its runner state (episode, rows) returned.

    A checkpoint can verify (its files match its manifest) and still not fit: a key missing,
    or tensors of another shape (written by another version or config).

    Raises:
        FileFormatError: the checkpoint does not hold what this run's algorithm needs.
    """
    where = rd.ckpt_dir / tag
    try:
        algo.restore(ckpt)
        runner = checked_runner_state(ckpt)
    except KeyError as err:
        raise FileFormatError(
            f"checkpoint {where} verifies but lacks {err}; it was not written by this run's "
            "algorithm (resume --restart trains again from episode 0)"
        ) from None
    except (TypeError, ValueError, IndexError, RuntimeError) as err:
        raise FileFormatError(
            f"checkpoint {where} verifies but does not fit this run's algorithm "
            f"({type(err).__name__}: {str(err)[:120]}); resume --restart trains again"
        ) from None
    return runner


def checked_runner_state(ckpt: Any) -> dict[str, Any]:
    """The runner's state of a checkpoint (episode, rows, eval_rows), checked.

    Every checkpoint a run writes holds it; one without it was not written by a run (export
    refuses it as resume does, though a policy alone would not need it).

    Raises:
        KeyError: a key is missing (named); ValueError: the episode is not a count.
    """
    runner = ckpt.state["runner"]
    for key in ("episode", "rows", "eval_rows"):
        runner[key]  # noqa: B018 - a KeyError names the missing key
    if not isinstance(runner["episode"], int) or not 0 <= runner["episode"]:
        raise ValueError("runner episode is not a count")
    return runner


def check_settings(config: RunConfig) -> None:
    """Check every setting the run config's own model cannot (raises ConfigError).

    The one check of the free tables, shared by ``show-config`` and every command that starts
    a run, so both refuse the same things: each ``[algorithms.NAME]`` table against its
    algorithm's model, and ``[env.options]`` (with the ``[env]`` keys) against the
    environment's bounds (:class:`~qnm_hw.env.config.ForestConfig`), before anything is built.
    """
    cls = load_algorithm(config.algo)
    for name in config.algorithms:  # a table of an unknown algorithm is a typo: say so
        load_algorithm(name).settings(config)
    cls.settings(config)
    try:
        ForestConfig.from_kwargs(config.env.forest_kwargs())
    except ConfigError as err:
        raise ConfigError(f"[env.options]: {err}") from None


def preflight(config: RunConfig) -> None:
    """Check the algorithm and the backends it uses can run here, before anything is written.

    The settings (:func:`check_settings`) and the checks of building the backends
    (:func:`qnm_hw.core.registry.check_backend`), without the build.
    """
    check_settings(config)
    cls = load_algorithm(config.algo)
    names = {"quantum": config.quantum.backend, "neuromorphic": config.neuro.backend}
    for kind in cls.backend_kinds:
        check_backend(names[kind], kind)


def with_settings(config: RunConfig) -> RunConfig:
    """``config`` with the algorithm's resolved settings, so ``config.toml`` says what ran."""
    cls = load_algorithm(config.algo)
    tables = {**config.algorithms, cls.table(): cls.settings(config).model_dump(mode="json")}
    return config.model_copy(update={"algorithms": tables})


def make_algorithm(config: RunConfig, spec: EnvSpec) -> Algorithm:
    """Instantiate the configured algorithm, then limit this process to one thread per library.

    The limit comes after the build, so that it also reaches the runtimes the backends load
    (:func:`~qnm_hw.core.threads.limit_threads`: on a busy machine numpy's default threads made
    the planner's exact distribution 50x slower).
    """
    algo = load_algorithm(config.algo)(config, spec)
    limit_threads()
    return algo


def join_seed_batch(algo: Algorithm, member: Member) -> None:
    """Make ``algo`` one seed of ``member``'s batch (raises TypeError if it cannot batch)."""
    if not isinstance(algo, SeedBatched):
        raise TypeError(f"{algo.name} does not take seed-batched updates")
    algo.join_seed_batch(member)


@dataclass
class EpisodeResult:
    """Metrics of one episode and, if recorded, its decision trace."""

    metrics: dict[str, float]
    trace: dict[str, np.ndarray] = field(default_factory=dict)


#: Columns of every episode's metrics row, whatever the algorithm (a comparison redoes a
#: protocol evaluation whose file lacks one: it was written before that column existed).
EPISODE_COLUMNS = (
    "return",
    "coverage",
    "violation_rate",
    "action_entropy",
    "policy_entropy",
    "state_diversity",
    "mutual_info",
)


@dataclass
class _EpisodeLog:
    """What one episode records step by step, and the metrics computed from it at the end."""

    actions: list[np.ndarray] = field(default_factory=list)
    probs: list[np.ndarray] = field(default_factory=list)
    symbols: list[np.ndarray] = field(default_factory=list)
    agent_ids: list[np.ndarray] = field(default_factory=list)
    counters: dict[str, float] = field(default_factory=lambda: defaultdict(float))
    timings: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    gauges: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    losses: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    trace: dict[str, list[np.ndarray]] = field(default_factory=lambda: defaultdict(list))

    def step(self, obs: np.ndarray, alive: np.ndarray, res: Any) -> None:
        """Log one decision of every agent (``res`` is the algorithm's ActResult)."""
        self.actions.append(np.where(alive, res.actions, -1))
        self.probs.append(res.action_probs[alive])
        self.symbols.append(info.situation_symbols(obs[alive]))
        self.agent_ids.append(np.flatnonzero(alive))
        for key, value in res.counters.items():
            self.counters[key] += float(value)
        for key, value in res.timings.items():
            self.timings[key].append(float(value))
        for key, value in res.gauges.items():
            self.gauges[key].append(float(value))

    def record(self, env: Any, obs: np.ndarray, res: Any, costs: Any) -> None:
        """Keep the step in the decision trace."""
        self.trace["obs"].append(obs.copy())
        self.trace["actions"].append(res.actions.copy())
        self.trace["costs"].append(np.asarray(costs).copy())
        self.trace["violation_codes"].append(np.asarray(env.violation_codes).copy())
        for key, value in res.trace.items():
            self.trace[key].append(np.asarray(value).copy())

    def metrics(self, env: Any, ret: np.ndarray, n_actions: int) -> dict[str, float]:
        """The episode's metrics row (column order is the CSV's)."""
        acted = np.stack(self.actions)  # [T, n], -1 where the agent was gone
        actions = acted[acted >= 0]
        dists = np.stack([info.empirical_distribution(a[a >= 0], n_actions) for a in acted.T])
        em = env.episode_metrics()
        metrics: dict[str, float] = {
            "return": float(ret.mean()),
            "coverage": float(em["coverage_fraction"]),
            "violations": float(sum(sum(v.values()) for v in em["violations"].values())),
            "violation_rate": float(em["violation_rate"]),
            "collisions": float(em["collisions"]),
        }
        for kind in next(iter(em["violations"].values())):
            metrics[f"violations_{kind}"] = float(sum(v[kind] for v in em["violations"].values()))
        metrics["action_entropy"] = float(
            info.entropy(info.empirical_distribution(actions, dists.shape[1]))
        )
        metrics["policy_entropy"] = float(info.entropy(np.concatenate(self.probs)).mean())
        metrics["js_diversity"] = info.js_divergence(dists)
        symbols = np.concatenate(self.symbols)
        metrics["mutual_info"] = info.mutual_information(symbols, actions)
        # What an agent's identity tells about its action beyond its situation. Logged, not
        # compared: observations within a situation still differ, so one shared policy scores
        # above 0 (the prior 0.205 at the paper preset); runs.diversity measures policies.
        metrics["state_diversity"] = info.conditional_mutual_information(
            np.concatenate(self.agent_ids), actions, symbols
        )
        for key, value in sorted(self.counters.items()):
            metrics[key] = value
        for key, values in sorted(self.gauges.items()):
            metrics[key] = float(np.mean(values))
        for key, values in sorted(self.timings.items()):
            metrics[f"{key}_latency_ms"] = float(np.mean(values))
        for key, values in sorted(self.losses.items()):
            metrics[f"loss_{key}"] = float(np.mean(values))
        return metrics


class Perception:
    """What the policy perceives at each step, and what is measured beside it.

    A hook of the episode loop (:func:`run_episode`): this base class passes the environment's
    observations as they are and measures nothing. The robustness evaluation
    (:mod:`qnm_hw.evaluation.robustness`) subclasses it to perturb what the policy sees
    (noise, dropout, stale readings, an adversary) while the environment, the rewards and the
    safety costs stay the true ones, and to watch a nominal twin decide on the true
    observations (Policy Deviation). An evaluation hook: a learner would learn from what it
    perceived.
    """

    def begin(self, obs: np.ndarray, seed: int) -> np.ndarray:
        """A new episode (``seed``: its environment seed); the first observations as seen."""
        return obs

    def perceive(self, obs: np.ndarray, alive: np.ndarray) -> np.ndarray:
        """The observations the policy is given for the environment's ``obs``."""
        return obs

    def decided(self, obs: np.ndarray, alive: np.ndarray, res: ActResult) -> None:
        """After each decision: the true ``obs`` and the policy's result ``res``."""

    def metrics(self, env: Any) -> dict[str, float]:
        """Columns added to the episode's metrics row."""
        return {}


def run_episode(
    env: Any,
    algo: Algorithm,
    *,
    seed: int,
    episode: int,
    explore: bool,
    learn: bool,
    record: bool = False,
    probe: DiversityProbe | None = None,
    perception: Perception | None = None,
) -> EpisodeResult:
    """Run one episode of ``algo`` on ``env``.

    Args:
        env: A ``forest_uav_v0`` parallel environment.
        algo: The algorithm; it sees each agent's own observation when acting (decentralised
            execution) and the global state when learning (centralised training).
        seed: Environment seed.
        episode: Episode index (for schedules).
        explore: Exploration on (training) or off (evaluation).
        learn: Call ``observe``/``end_episode`` (training) or not (evaluation).
        record: Keep the per-step decision trace.
        probe: Measure the behavioural diversity (column ``snd``) on this episode's
            observations with a second instance of the algorithm (:mod:`~qnm_hw.runs.diversity`).
        perception: What the algorithm is given instead of the true observations, and the
            columns it adds (:class:`Perception`; default: the observations as they are).
            The probe, the trace and the transitions get what the algorithm perceived.
    """
    t0 = time.perf_counter()
    view = perception if perception is not None else Perception()
    env.reset(seed=seed)
    obs = env.observe_all()
    seen = view.begin(obs, seed)
    algo.begin_episode(seen, explore=explore, episode=episode, record=record)
    log, ret = _rollout(
        env,
        obs,
        lambda o: algo.act(o, explore=explore),
        record,
        algo.observe if learn else None,
        probe,
        view,
        seen,
    )
    metrics = log.metrics(env, ret, algo.spec.n_actions)
    if probe is not None:
        metrics["snd"] = probe.value()
    metrics.update(view.metrics(env))
    if learn:
        metrics.update(algo.end_episode(metrics))
    return _finish(env, log, metrics, record, t0)


def run_policy_episode(
    env: Any, policy: Policy, *, seed: int, record: bool = False
) -> EpisodeResult:
    """One greedy episode of a learner-free :class:`~qnm_hw.algorithms.base.Policy` on ``env``.

    The same loop, metrics and trace as :func:`run_episode` in evaluation (no exploration, no
    learning), for a policy that exists without its learner (a bundle's, a port's).
    """
    t0 = time.perf_counter()
    env.reset(seed=seed)
    obs = env.observe_all()
    policy.reset(record=record)
    log, ret = _rollout(env, obs, policy.act, record, None, None, Perception(), obs)
    return _finish(env, log, log.metrics(env, ret, policy.n_actions), record, t0)


def _rollout(
    env: Any,
    obs: np.ndarray,
    act: Callable[[np.ndarray], ActResult],
    record: bool,
    observe: Callable[[Transition], dict[str, float]] | None,
    probe: DiversityProbe | None,
    view: Perception,
    seen: np.ndarray,
) -> tuple[_EpisodeLog, np.ndarray]:
    """Step ``env`` with ``act`` until every agent is done; ``observe``: learn from each step.

    ``obs`` are the environment's first observations, ``seen`` what ``view`` made of them.
    """
    alive = np.ones(obs.shape[0], dtype=bool)
    ret = np.zeros(obs.shape[0])
    log = _EpisodeLog()
    if probe is not None:
        probe.begin()
    while alive.any():
        if probe is not None:
            probe.step(seen, alive)
        state = env.state() if observe is not None else None
        t_act = time.perf_counter()
        res = act(seen)
        # The whole decision of every algorithm, timed the same way (``decision_latency_ms``).
        log.timings["decision"].append((time.perf_counter() - t_act) * 1e3)
        view.decided(obs, alive, res)
        next_obs, rewards, costs, terminated, truncated = env.step_array(res.actions)
        ret += rewards
        log.step(seen, alive, res)
        if record:
            log.record(env, seen, res, costs)
        if observe is not None:
            tr = Transition(
                obs=seen,
                state=state,
                actions=res.actions,
                rewards=rewards,
                costs=costs,
                next_obs=next_obs,
                next_state=env.state(),
                terminated=terminated,
                truncated=truncated,
                alive=alive.copy(),
            )
            for key, value in observe(tr).items():
                log.losses[key].append(float(value))
        obs = next_obs
        alive = ~(terminated | truncated)
        seen = view.perceive(obs, alive) if alive.any() else obs
    return log, ret


def _finish(
    env: Any, log: _EpisodeLog, metrics: dict[str, float], record: bool, t0: float
) -> EpisodeResult:
    metrics["episode_time_s"] = time.perf_counter() - t0
    if not record:
        return EpisodeResult(metrics)
    out = {key: np.stack(v) for key, v in log.trace.items()}
    out["positions"] = env.trajectory()
    out["footprint_counts"] = env.footprint_counts
    return EpisodeResult(metrics, out)


ProgressFn = Callable[[str, int, int, dict[str, float]], None]
"""Progress of a phase: (phase, steps done, steps in the phase, metrics).

Called once when the phase starts (with the steps done before, and empty metrics), then after
each step with that step's metrics.

Phases: ``training`` (one step per episode) and ``evaluation`` (one per episode of the final,
recorded evaluation).
"""


def evaluate_episodes(
    env: Any,
    algo: Algorithm,
    config: RunConfig,
    *,
    after_episode: int,
    record_first: bool = False,
    progress: ProgressFn | None = None,
    probe: DiversityProbe | None = None,
) -> tuple[list[dict[str, float]], dict[str, np.ndarray]]:
    """Evaluation without exploration on the run's fixed evaluation seeds.

    ``probe`` measures the behavioural diversity of each episode (see :func:`run_episode`).
    """
    rows, trace = [], {}
    total = config.train.eval_episodes
    if progress is not None:
        progress("evaluation", 0, total, {})
    for k in range(total):
        res = run_episode(
            env,
            algo,
            seed=episode_seed(config.seed, k, evaluation=True),
            episode=after_episode,
            explore=False,
            learn=False,
            record=record_first and k == 0,
            probe=probe,
        )
        rows.append({"after_episode": after_episode, "eval_episode": k, **res.metrics})
        trace = trace or res.trace
        if progress is not None:
            progress("evaluation", k + 1, total, res.metrics)
    return rows, trace


def train(
    config: RunConfig,
    *,
    resume: bool = False,
    replace: bool = False,
    checkpoint: str | None = None,
    restart: bool = False,
    progress: ProgressFn | None = None,
    on_start: Callable[[int], None] | None = None,
    seed_batch: Member | None = None,
) -> Path:
    """Train ``config.algo`` in ``config.out``: checkpoint each episode, evaluate periodically.

    Everything checkable without building is checked first; then the resolved config is
    written, so a run killed at any later moment (even while the simulators start) resumes.
    If building the environment or the algorithm fails, what this call wrote is removed again,
    so a run that cannot start leaves nothing on disk.

    Args:
        config: The resolved run config.
        resume: Continue from the newest verified checkpoint in ``config.out``.
        replace: Start afresh in ``config.out``: the previous run's own files go (config,
            metrics, checkpoints, trace, figures, report); anything else there stays
            (``evaluations/``, a user's notes).
        checkpoint: With ``resume``, continue from this checkpoint tag (``ep-000005``) instead
            of the newest; the later checkpoints belong to the abandoned continuation and are
            removed.
        restart: With ``resume``: discard the run's checkpoints and train from episode 0.
        progress: Called after every step of each phase (:data:`ProgressFn`).
        on_start: Called once set-up succeeded, with the first episode to run.
        seed_batch: This run is one seed of a seed batch (:mod:`qnm_hw.core.lockstep`): the
            algorithm (a :class:`~qnm_hw.algorithms.base.SeedBatched` one) takes its learning
            updates together with the batch's other seeds, to the same bits as alone.

    Raises:
        UserError: the run directory already holds a run (and ``resume`` is False), is locked
            by another process, or a backend cannot be used.
    """
    config = with_run_dir(config)
    if checkpoint is not None and not resume:
        raise UserError("a checkpoint to start from is for resuming; use `qnm-hw resume`")
    check_start(config, resume=resume, replace=replace, checkpoint=checkpoint, restart=restart)
    config = with_settings(config)
    rd = RunDirectory(config.out)
    folder_existed = rd.path.exists()
    with rd.locked():
        fresh = not (rd.path / "config.toml").exists()
        try:
            check_start(config, resume=resume, replace=replace, restart=restart)  # under the lock
            if replace and not resume:
                rd.clear_run()
                fresh = True
            if resume and restart:
                rd.discard_checkpoints()
            start_from = rd.rewind_to(checkpoint) if checkpoint is not None else None
            save_config(config, rd.path / "config.toml")
            env = make_env(config)
            algo = make_algorithm(config, env_spec(env))
            if seed_batch is not None:
                join_seed_batch(algo, seed_batch)
        except Exception:
            # A run that cannot start leaves nothing behind: no config, no lock, no folder it
            # made. Not on KeyboardInterrupt/SystemExit: an interrupted start stays resumable.
            if fresh:
                rd.discard_unstarted(remove_folder=not folder_existed)
            raise
        try:
            record_provenance(rd, config, resumed=resume, hardware=hardware_provenance(algo))
            latest = start_from or (rd.load_latest() if resume else None)
            if resume and latest is None and rd.checkpoint_tags():
                # Verified before, yet none loads (its bytes changed since, or does not parse).
                raise _cannot_resume(rd, "no checkpoint loads")
            _train_loop(config, rd, env, algo, latest, progress, on_start)
        finally:
            algo.close()
            env.close()
    return rd.path


#: Each train() call of a run appends one session: commit, library versions, config hash, time.
PROVENANCE_FILE = "provenance.json"


def is_shielded(config: RunConfig) -> bool:
    """Whether the run's actions pass the shield: an ``ALGO+shield`` row, or the hybrid's own."""
    cls = load_algorithm(config.algo)
    return config.algo.endswith(SHIELD_SUFFIX) or (cls.shields_itself and config.safety.shield)


def record_provenance(
    rd: RunDirectory,
    config: RunConfig,
    *,
    resumed: bool,
    hardware: dict[str, Any] | None = None,
) -> None:
    """Append this session to the run's ``provenance.json`` (a fresh run starts the list).

    The first session is the commit the run was trained on; a resumed run's later sessions say
    where it continued, so a comparison can flag a row whose runs mix commits. Each session
    also says what it executed on (``hardware``: :func:`~qnm_hw.runs.hardware.
    hardware_provenance`: the calibration records, the mitigation ``auto`` chose, the layout).
    """
    path = rd.path / PROVENANCE_FILE
    sessions = json.loads(path.read_text())["sessions"] if resumed and path.is_file() else []
    session = {**run_provenance(config.model_dump(mode="json")), "resumed": resumed}
    if hardware is not None:
        session["hardware"] = hardware
    sessions.append(session)
    write_json_atomic(
        path,
        {
            "algo": config.algo,
            "seed": config.seed,
            "shielded": is_shielded(config),
            "sessions": sessions,
        },
    )


def read_provenance(run_dir: str | Path) -> dict[str, Any] | None:
    """A run's ``provenance.json``, or None (a run trained before runs recorded it)."""
    path = Path(run_dir) / PROVENANCE_FILE
    return json.loads(path.read_text()) if path.is_file() else None


def _train_loop(
    config: RunConfig,
    rd: RunDirectory,
    env: Any,
    algo: Algorithm,
    latest: tuple[str, Checkpoint] | None,
    progress: ProgressFn | None,
    on_start: Callable[[int], None] | None,
) -> None:
    """Episodes from checkpoint ``latest`` (or 0) to the end, then the final recorded evaluation."""
    rows: list[dict[str, Any]] = []
    eval_rows: list[dict[str, Any]] = []
    start = 0
    if latest is not None:
        runner = restore_checkpoint(algo, rd, *latest)
        start = runner["episode"]
        # Checkpoint state is JSON with sorted keys: put the columns back in their first order.
        rows = _in_order(runner["rows"], runner.get("columns", []))
        eval_rows = _in_order(runner["eval_rows"], runner.get("eval_columns", []))
    if on_start is not None:
        on_start(start)
    if progress is not None and start < config.train.episodes:
        progress("training", start, config.train.episodes, {})
    scalars = ScalarLog(rd.path) if config.train.tensorboard else None
    for ep in range(start, config.train.episodes):
        res = run_episode(
            env,
            algo,
            seed=episode_seed(config.seed, ep),
            episode=ep,
            explore=True,
            learn=algo.learns,
        )
        rows.append({"episode": ep, **res.metrics})
        more: list[dict[str, Any]] = []
        if (ep + 1) % config.train.eval_every == 0 or ep + 1 == config.train.episodes:
            more, _ = evaluate_episodes(env, algo, config, after_episode=ep + 1)
            eval_rows.extend(more)
        if scalars is not None:
            scalars.episode(ep + 1, res.metrics)
            scalars.evaluation(ep + 1, more)
        if (ep + 1) % config.train.checkpoint_every == 0 or ep + 1 == config.train.episodes:
            ckpt = algo.checkpoint()
            ckpt.state["runner"] = {
                "episode": ep + 1,
                "rows": rows,
                "eval_rows": eval_rows,
                "columns": _columns(rows),
                "eval_columns": _columns(eval_rows),
            }
            rd.save_checkpoint(f"ep-{ep + 1:06d}", ckpt, keep=config.train.keep_checkpoints)
        rd.write_metrics(rows)
        rd.write_metrics(eval_rows, "eval.csv")
        if progress is not None:
            progress("training", ep + 1, config.train.episodes, res.metrics)
    if scalars is not None:
        scalars.close()
    _, trace = evaluate_episodes(
        env, algo, config, after_episode=config.train.episodes, record_first=True, progress=progress
    )
    _save_trace(rd, trace)
    graph = algo.explain(trace)
    if graph is not None:
        write_json_atomic(rd.path / "causal_graph.json", graph)


def _columns(rows: list[dict[str, Any]]) -> list[str]:
    """The rows' keys in first-seen order (the order of the CSV's columns)."""
    return list(dict.fromkeys(k for row in rows for k in row))


def _in_order(rows: list[dict[str, Any]], columns: list[str]) -> list[dict[str, Any]]:
    """Each row with its keys in ``columns``' order (keys not listed keep theirs, after)."""
    rank = {k: i for i, k in enumerate(columns)}
    return [dict(sorted(row.items(), key=lambda kv: rank.get(kv[0], len(rank)))) for row in rows]


def _save_trace(rd: RunDirectory, trace: dict[str, np.ndarray]) -> None:
    write_npz_atomic(rd.path / "trace.npz", trace, compressed=True)


def load_run_config(run_dir: str | Path) -> RunConfig:
    """The resolved config saved in a run directory."""
    path = Path(run_dir) / "config.toml"
    if not os.path.lexists(path):
        raise UserError(f"{run_dir} is not a run directory (no config.toml); check --run")
    data = read_config_file(path)
    return load_config(
        preset=data.get("preset") if data.get("preset") != "custom" else None, config_file=path
    )


def resume(
    run_dir: str | Path, progress: ProgressFn | None = None, checkpoint: str | None = None
) -> Path:
    """Continue a run from its newest verified checkpoint (or the one tagged ``checkpoint``)."""
    config = load_run_config(run_dir)
    config = config.model_copy(update={"out": str(run_dir)})
    return train(config, resume=True, progress=progress, checkpoint=checkpoint)


def evaluation_config(
    config: RunConfig,
    *,
    quantum: str | None = None,
    neuro: str | None = None,
    episodes: int | None = None,
    seed: int | None = None,
    safety: bool = True,
    env_options: dict[str, Any] | None = None,
    ablate: tuple[str, ...] = (),
) -> RunConfig:
    """A run's config as :func:`evaluate_run` evaluates it (arguments as there), validated.

    ``ablate``: evaluation-time ablations (:data:`~qnm_hw.hybrid.config.DECISION_ABLATIONS`)
    applied on top.
    """
    update: dict[str, Any] = ablation_overrides(check_decision_ablations(ablate))
    for section in ("quantum", "neuro", "train", "safety", "env"):
        update[section] = dict(update.get(section, {}))
    if env_options:
        update["env"]["options"] = {**config.env.options, **env_options}
    if quantum is not None:
        update["quantum"]["backend"] = quantum
    if neuro is not None:
        update["neuro"]["backend"] = neuro
    if episodes is not None:
        update["train"]["eval_episodes"] = episodes
    if seed is not None:
        update["seed"] = seed
    if not safety:
        update = merge_tables(update, SAFETY_OFF)
    return config.updated(update)


def evaluate_run(
    run_dir: str | Path,
    *,
    quantum: str | None = None,
    neuro: str | None = None,
    episodes: int | None = None,
    seed: int | None = None,
    safety: bool = True,
    progress: ProgressFn | None = None,
    env_options: dict[str, Any] | None = None,
    name: str | None = None,
    diversity: bool = False,
) -> tuple[list[dict[str, float]], Path]:
    """Evaluate a trained run's newest checkpoint, optionally on other backends.

    Args:
        run_dir: A run directory written by :func:`train`.
        quantum: Quantum backend profile to execute on (default: the run's).
        neuro: Neuromorphic backend profile to execute on (default: the run's).
        episodes: Evaluation episodes (default: the run's ``eval_episodes``).
        seed: Master seed of the evaluation episodes (default: the run's).
        safety: False switches every safety layer off (masking, guard, fusion, smoothing,
            the shield; Lagrangian shaping is a training-time layer and has no effect here).
        progress: Called per evaluation episode (phase ``evaluation``, :data:`ProgressFn`).
        env_options: Environment options to change (e.g. ``{"world_seed": None}``: unseen
            worlds, a new forest every episode).
        name: Stem of the CSV under ``evaluations/`` (default: ``<quantum>+<neuro>``).
        diversity: Also measure the behavioural diversity (column ``snd``) with a second
            instance restored from the same checkpoint (:mod:`~qnm_hw.runs.diversity`); the
            other columns are the same as without it.

    Returns:
        The per-episode rows and the CSV they were written to (``evaluations/``).
    """
    rd = RunDirectory(run_dir)
    config = evaluation_config(
        load_run_config(run_dir),
        quantum=quantum,
        neuro=neuro,
        episodes=episodes,
        seed=seed,
        safety=safety,
        env_options=env_options,
    )
    with rd.locked():
        latest = rd.load_latest()
        if latest is None:
            raise UserError(f"{run_dir} has no verified checkpoint to evaluate; train it first")
        env = make_env(config)
        algos = [make_algorithm(config, env_spec(env)) for _ in range(1 + diversity)]
        try:
            for algo in algos:
                restore_checkpoint(algo, rd, *latest)
            episode = config.train.episodes
            probe = DiversityProbe(algos[1], episode=episode) if diversity else None
            rows, _ = evaluate_episodes(
                env, algos[0], config, after_episode=episode, progress=progress, probe=probe
            )
        finally:
            for algo in algos:
                algo.close()
        if name is None:
            q_name, n_name = Path(config.quantum.backend).stem, Path(config.neuro.backend).stem
            name = f"{q_name}+{n_name}{'' if safety else '-nosafety'}"
        path = rd.write_metrics(rows, f"evaluations/{name}.csv")
    return rows, path
