"""``hybrid@untrained``: the protocol's untrained-network control (issue 33, item 5).

For each hybrid run of a comparison, its network and planner as they are at episode 0, before
any demonstration or update, evaluated by the protocol: the run's own config and master seed
build the learner (its initialisation is a function of the seed, so this is what an episode-0
checkpoint of that run holds; :func:`untrained_is_the_seeds_initialisation` checks it), and it
plays the protocol's training-world evaluation episodes, the same evaluation seeds as the
trained run's ``evaluations/protocol.csv`` (``episode_seed(seed, k, evaluation=True)``), with the
behavioural diversity probe, into ``evaluations/untrained.csv`` beside them. The spike-entropy
and who-decided families compare the trained hybrid's protocol evaluation with these rows
(:func:`bench.fair_analysis.untrained_values` reads them).

Usage: ``python -m bench.fair_untrained DIR [--first-seed 1000 --seeds 24]`` (resumable: a run
whose file is complete is skipped); ``python -m bench.fair_analysis DIR --untrained`` does it
before the analysis.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from qnm_hw.evaluation.compare.runner import read_rows
from qnm_hw.evaluation.compare.tasks import PROTOCOL_EPISODES, PROTOCOL_FILES, is_finished
from qnm_hw.runs.directory import RunDirectory
from qnm_hw.runs.diversity import DiversityProbe
from qnm_hw.runs.driver import (
    env_spec,
    evaluate_episodes,
    evaluation_config,
    load_run_config,
    make_algorithm,
    make_env,
)

#: Where the untrained control's protocol evaluation of a hybrid run lies (in its run folder).
UNTRAINED_FILE = "evaluations/untrained.csv"


def evaluate_untrained(run_dir: str | Path, episodes: int = PROTOCOL_EPISODES) -> Path:
    """The run's untrained learner on the protocol's training-world episodes; the CSV path.

    ``after_episode`` is 0 (the network has seen nothing); evaluation never explores, so the
    prior's demonstration phase (exploration only) does not act either.
    """
    rd = RunDirectory(run_dir)
    config = evaluation_config(load_run_config(run_dir), episodes=episodes)
    env = make_env(config)
    algos = [make_algorithm(config, env_spec(env)) for _ in range(2)]
    try:
        probe = DiversityProbe(algos[1], episode=0)
        rows, _ = evaluate_episodes(env, algos[0], config, after_episode=0, probe=probe)
    finally:
        for algo in algos:
            algo.close()
        env.close()
    return rd.write_metrics(rows, UNTRAINED_FILE)


def has_untrained(run_dir: str | Path, episodes: int = PROTOCOL_EPISODES) -> bool:
    """Whether the run's control file exists with ``episodes`` rows and the protocol's columns."""
    path = Path(run_dir) / UNTRAINED_FILE
    if not path.is_file():
        return False
    rows = read_rows(path)
    protocol = Path(run_dir) / PROTOCOL_FILES["eval"]
    wanted = set(read_rows(protocol)[0]) if protocol.is_file() else {"snd"}
    return len(rows) == episodes and wanted <= set(rows[0])


def evaluate_controls(
    folder: str | Path, seeds: list[int], episodes: int = PROTOCOL_EPISODES, row: str = "hybrid"
) -> list[int]:
    """:func:`evaluate_untrained` for every finished run of ``row`` missing it; the seeds done."""
    done = []
    for k in seeds:
        run_dir = Path(folder) / "runs" / row / f"seed-{k}"
        if not run_dir.is_dir() or has_untrained(run_dir, episodes):
            continue
        if is_finished(run_dir, load_run_config(run_dir).train.episodes):
            evaluate_untrained(run_dir, episodes)
            done.append(k)
    return done


def untrained_is_the_seeds_initialisation(run_dir: str | Path) -> bool:
    """Whether two learners built from the run's config hold the same state (so the control is
    a function of the seed alone, as an episode-0 checkpoint would be)."""
    config = load_run_config(run_dir)
    env = make_env(config)
    a, b = (make_algorithm(config, env_spec(env)) for _ in range(2))
    try:
        ca, cb = a.checkpoint(), b.checkpoint()
        same = (
            sorted(ca.tensors) == sorted(cb.tensors)
            and all(torch.equal(ca.tensors[k], cb.tensors[k]) for k in ca.tensors)
            and sorted(ca.arrays) == sorted(cb.arrays)
            and all(np.array_equal(ca.arrays[k], cb.arrays[k]) for k in ca.arrays)
            and json.dumps(ca.state, sort_keys=True, default=str)
            == json.dumps(cb.state, sort_keys=True, default=str)
        )
    finally:
        a.close()
        b.close()
        env.close()
    return same


def main(argv: list[str] | None = None) -> None:
    """``python -m bench.fair_untrained DIR``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--first-seed", type=int, default=1000)
    ap.add_argument("--seeds", type=int, default=24)
    ap.add_argument("--episodes", type=int, default=PROTOCOL_EPISODES)
    args = ap.parse_args(argv)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    done = evaluate_controls(args.folder, seeds, args.episodes)
    print(f"untrained control evaluated for seeds {done or 'none (all present or unfinished)'}")


if __name__ == "__main__":
    main()
