"""Evaluate a trained run under every condition of some sweeps, and nominally, episode by episode.

Every condition runs the run's newest checkpoint greedily on the same evaluation episodes
(``episode_seed(seed, k, evaluation=True)``, the seeds ``evaluate`` uses) as the nominal
evaluation, so episode k of each condition and of nominal start from the same state. Each
condition starts from the checkpoint again (the policy's random streams included) and has a
nominal twin beside it for Policy Deviation (:mod:`~qnm_hw.evaluation.robustness.perceive`).

How each target is applied, for every algorithm alike: observation perturbations through the
episode loop's perception hook (:class:`~qnm_hw.runs.driver.Perception`), transitions through
the environment's options, hardware through the backend profiles the policy builds from
(:mod:`~qnm_hw.evaluation.robustness.hardware`). A condition that cannot apply to a run says
why instead of numbers: ``not applicable`` (nothing for it to act on: a quantum perturbation
of a policy without a quantum backend, an Aer noise scale on a noiseless simulator) or ``not
available`` (an attack on a policy that declares no
:class:`~qnm_hw.algorithms.base.DifferentiablePolicy`: random, whose actions ignore the
observation). The hybrid is attacked through its policy object's scores, the spiking
network's Q-values given the plans in force
(:meth:`~qnm_hw.hybrid.policy.HybridPolicy.action_scores`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from qnm_hw.algorithms.base import Algorithm, scored
from qnm_hw.core.config import RunConfig
from qnm_hw.core.errors import UserError
from qnm_hw.evaluation.robustness.hardware import condition_backends
from qnm_hw.evaluation.robustness.perceive import RobustPerception
from qnm_hw.evaluation.robustness.perturbations import Condition, Sweep
from qnm_hw.runs.directory import RunDirectory
from qnm_hw.runs.driver import (
    env_spec,
    episode_seed,
    evaluation_config,
    load_run_config,
    make_algorithm,
    make_env,
    restore_checkpoint,
    run_episode,
)

#: The columns kept of every episode (those the algorithm has; failovers: the hybrid's).
ROW_KEYS = (
    "return",
    "coverage",
    "violation_rate",
    "collisions",
    "policy_deviation",
    "decision_disagreement",
    "policy_tv",
    "actuator_slips",
    "wind_drifts",
    "failovers",
    "quantum_failovers",
    "neuro_failovers",
)
ProgressFn = Callable[[str, int, int, dict[str, float]], None]


@dataclass
class ConditionRows:
    """One condition's episodes, or why it has none.

    Attributes:
        condition: What was applied.
        status: ``ok``, ``not applicable`` or ``not available``.
        reason: Why it is not ``ok`` ("" when it is).
        rows: One row per evaluation episode (:data:`ROW_KEYS`).
    """

    condition: Condition | None
    status: str = "ok"
    reason: str = ""
    rows: list[dict[str, float]] = field(default_factory=list)


@dataclass
class _Setting:
    """What one evaluation of a run needs: its config, environment, checkpoint, twin."""

    config: RunConfig
    rd: RunDirectory
    latest: Any
    env: Any
    algo: Algorithm
    twin: Algorithm


def env_options(condition: Condition, config: RunConfig) -> dict[str, Any]:
    """The environment options of a condition's transition perturbations ({} if none)."""
    out: dict[str, Any] = {}
    for p in condition.of("transition"):
        if p.kind == "actuator-noise":
            out["actuator_noise"] = p.strength
        elif p.kind == "wind":
            out.update(wind=p.strength, wind_direction=p.direction)
        elif p.kind == "fast-obstacles":
            out["obstacle_speed"] = config.env.options.get("obstacle_speed", 1) + int(p.strength)
    if out:
        mix = [v for p in condition.of("transition") for v in (p.seed, p.stream())]
        out["disturbance_seed"] = int(np.random.SeedSequence(mix).generate_state(1)[0])
    return out


def why_not(condition: Condition, s: _Setting) -> tuple[str, str]:
    """``(status, reason)`` of a condition the run's algorithm or forest cannot take, else ok."""
    algo = s.config.algo
    for p in condition.perturbations:
        if p.kind == "adversarial" and scored(s.algo) is None:
            return "not available", (
                f"{algo} does not implement DifferentiablePolicy.action_scores "
                "(qnm_hw.algorithms.base): its decision exposes no scores for an attack of "
                "this budget to aim at"
            )
        if p.kind == "fast-obstacles" and s.env.unwrapped.config.n_dynamic_obstacles == 0:
            return "not applicable", "the forest has no dynamic obstacles"
    return "ok", ""


def _episodes(
    s: _Setting,
    env: Any,
    algo: Algorithm,
    condition: Condition | None,
    progress: Callable[[dict[str, float]], None],
) -> list[dict[str, float]]:
    """The evaluation episodes of ``algo`` (restored here, with the twin) under ``condition``."""
    for a in (algo, s.twin):
        restore_checkpoint(a, s.rd, *s.latest)
    policy = scored(algo)
    perception = RobustPerception(
        condition.of("observation") if condition is not None else [],
        policy,
        s.twin,
        deterministic=policy is not None,
        episode=s.config.train.episodes,
    )
    rows = []
    for k in range(s.config.train.eval_episodes):
        res = run_episode(
            env,
            algo,
            seed=episode_seed(s.config.seed, k, evaluation=True),
            episode=s.config.train.episodes,
            explore=False,
            learn=False,
            perception=perception,
        )
        rows.append({key: float(res.metrics[key]) for key in ROW_KEYS if key in res.metrics})
        progress(res.metrics)
    return rows


def _condition(s: _Setting, condition: Condition, progress: Callable) -> ConditionRows:
    """One condition's rows: its backends and environment built, the policy restored."""
    status, reason = why_not(condition, s)
    kinds = type(s.algo).backend_kinds
    backends = condition_backends(condition, s.config, kinds) if status == "ok" else None
    if backends is not None and backends.reason:
        status, reason = "not applicable", backends.reason
    if status != "ok":
        return ConditionRows(condition, status, reason)
    options = env_options(condition, s.config)
    hardware = backends.quantum is not None or backends.neuro is not None
    cfg = evaluation_config(
        s.config, quantum=backends.quantum, neuro=backends.neuro, env_options=options
    )
    env = make_env(cfg) if options else s.env
    algo = make_algorithm(cfg, env_spec(env)) if hardware else s.algo
    try:
        return ConditionRows(condition, rows=_episodes(s, env, algo, condition, progress))
    finally:
        if hardware:
            algo.close()
        if options:
            env.close()


def _counted(s: _Setting, condition: Condition, step: Callable) -> ConditionRows:
    """:func:`_condition`, its episodes counted as done where it has none (progress)."""
    out = _condition(s, condition, step)
    if out.status != "ok":
        for _ in range(s.config.train.eval_episodes):
            step({})
    return out


def evaluate_robustness(
    run_dir: str | Path,
    sweeps: list[Sweep],
    *,
    episodes: int | None = None,
    progress: ProgressFn | None = None,
    ablate: tuple[str, ...] = (),
) -> tuple[RunConfig, ConditionRows, list[list[ConditionRows]]]:
    """The nominal rows and every sweep's conditions' rows of a run's newest checkpoint.

    Args:
        run_dir: A trained run directory.
        sweeps: What to apply (:func:`~.perturbations.parse_spec`).
        episodes: Evaluation episodes per condition (default: the run's ``eval_episodes``).
        progress: Called per episode (phase ``robustness``).
        ablate: Decision-time layers of the hybrid removed from the policy evaluated, nominal
            and twin included (:data:`~qnm_hw.hybrid.config.DECISION_ABLATIONS`): the same
            weights without, e.g., its fusion and failover.

    Returns:
        ``(the evaluation config, nominal, rows per sweep and condition)``.

    Raises:
        UserError: not a run, no verified checkpoint, a perturbation that cannot be built, or
            an ablation of a run that is not the hybrid's.
    """
    run_config = load_run_config(run_dir)
    if ablate and run_config.algo != "hybrid":
        raise UserError(
            f"--ablate removes layers of the hybrid's decision; {run_dir} is a "
            f"{run_config.algo} run (evaluate it without --ablate)"
        )
    config = evaluation_config(run_config, episodes=episodes, ablate=ablate)
    total = config.train.eval_episodes * (1 + sum(len(sw.conditions) for sw in sweeps))
    done = [0]

    def step(metrics: dict[str, float]) -> None:
        done[0] += 1
        if progress is not None:
            progress("robustness", done[0], total, metrics)

    rd = RunDirectory(run_dir)
    with rd.locked():
        latest = rd.load_latest()
        if latest is None:
            raise UserError(f"{run_dir} has no verified checkpoint to evaluate; train it first")
        if progress is not None:
            progress("robustness", 0, total, {})
        env = make_env(config)
        algo, twin = (make_algorithm(config, env_spec(env)) for _ in range(2))
        s = _Setting(config, rd, latest, env, algo, twin)
        try:
            nominal = ConditionRows(None, rows=_episodes(s, env, algo, None, step))
            out = [[_counted(s, c, step) for c in sw.conditions] for sw in sweeps]
        finally:
            algo.close()
            twin.close()
            env.close()
    return config, nominal, out
