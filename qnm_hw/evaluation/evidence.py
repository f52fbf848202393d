"""Evidence of learning: a trained policy against its references on the same evaluation seeds.

For each seed, a run is trained, then evaluated without exploration on ``eval_episodes`` of the
run's fixed evaluation seeds (disjoint from training), next to three references evaluated on
exactly the same episodes:

* ``random`` — the uniform-random policy;
* ``untrained`` — the same algorithm, freshly initialised (its weights before any update);
* ``safety_off`` — the trained policy with every safety layer switched off (amplitude
  masking, spiking guard, fusion/failover, smoothing, the shield).

``qnm-hw evidence --seeds 3`` prints the table; ``OUT/evidence.json`` keeps the rows. The
evaluation is 10 episodes per policy by default, as in ``compare``'s protocol, not the preset's
``eval_episodes`` (1 in the demo preset, where one episode's coverage decided the verdict: at
that size seed 1's trained policy covered 0.366 of the forest against random's 0.379).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from qnm_hw.core.atomic import check_output_path, write_json_atomic
from qnm_hw.core.config import RunConfig, load_config
from qnm_hw.runs.directory import RunDirectory
from qnm_hw.runs.driver import (
    env_spec,
    evaluate_episodes,
    evaluate_run,
    evaluation_config,
    make_algorithm,
    make_env,
    train,
)


def _eval(config: RunConfig, restore_from: Path | None = None) -> dict[str, float]:
    env = make_env(config)
    algo = make_algorithm(config, env_spec(env))
    try:
        if restore_from is not None:
            latest = RunDirectory(restore_from).load_latest()
            assert latest is not None, f"no checkpoint in {restore_from}"
            algo.restore(latest[1])
        rows, _ = evaluate_episodes(env, algo, config, after_episode=config.train.episodes)
    finally:
        algo.close()
        env.close()
    return {
        k: float(np.mean([r[k] for r in rows])) for k in ("coverage", "violation_rate", "return")
    }


def evidence(
    out: Path,
    seeds: int = 3,
    preset: str = "demo",
    overrides: dict[str, Any] | None = None,
    eval_episodes: int = 10,
) -> list[dict[str, Any]]:
    """Train ``seeds`` runs under ``out``, evaluate them against the references.

    Args:
        out: Folder for the runs and ``evidence.json``.
        seeds: Trained runs, one per master seed ``0 .. seeds - 1``.
        preset: The runs' preset.
        overrides: Config keys to change (training and evaluation alike).
        eval_episodes: Evaluation episodes of every policy, the same ones for all four.

    Returns the rows, also written to ``out/evidence.json``.
    """
    load_config(preset, overrides=overrides)  # a bad preset or override: refused before any run
    check_output_path(out, folder=True, what="evidence folder")
    rows = []
    for seed in range(seeds):
        run_dir = out / f"seed-{seed}"
        base = {**(overrides or {}), "seed": seed, "out": str(run_dir)}
        trained_config = load_config(preset, overrides=base)
        # replace: the previous run's own files go, nothing else in the folder (issue 39).
        train(trained_config, replace=True)
        config = evaluation_config(trained_config, episodes=eval_episodes)
        trained = _eval(config, restore_from=run_dir)
        untrained = _eval(config)
        random_config = load_config(preset, overrides={**base, "algo": "random"})
        random = _eval(evaluation_config(random_config, episodes=eval_episodes))
        off_rows, _ = evaluate_run(run_dir, safety=False, episodes=eval_episodes)
        off = float(np.mean([r["violation_rate"] for r in off_rows]))
        rows.append(
            {
                "seed": seed,
                "trained_coverage": trained["coverage"],
                "untrained_coverage": untrained["coverage"],
                "random_coverage": random["coverage"],
                "trained_violation_rate": trained["violation_rate"],
                "safety_off_violation_rate": off,
                "untrained_violation_rate": untrained["violation_rate"],
                "random_violation_rate": random["violation_rate"],
            }
        )
    write_json_atomic(Path(out) / "evidence.json", rows)
    return rows
