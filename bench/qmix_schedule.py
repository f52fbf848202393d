"""QMIX/VDN's two schedules on the tiny forest: PyMARL's values scaled to the run's budget
(``schedule = "budget"``) against the values as written (``"literal"``).

Each algorithm trains 30 episodes on ``TINY_KWARGS`` (12x12x5, 2 agents, 30 steps) per seed;
the number is the final greedy evaluation's mean coverage over 5 episodes, the measurement in
:mod:`qnm_hw.algorithms.vdn`'s docstring. Prints one line per (algorithm, schedule); writes
nothing (runs go to a temporary folder). About 45 s on 2 cores.

Usage: ``python -m bench.qmix_schedule [ALGO ...]`` (default ``qmix vdn``).
"""

from __future__ import annotations

import csv
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from qnm_hw.core.config import load_config
from qnm_hw.env.config import TINY_KWARGS
from qnm_hw.runs.driver import train

SEEDS = (0, 1, 2)
EPISODES = 30


def coverage(algo: str, schedule: str, seed: int, out: Path) -> float:
    """Final greedy coverage (mean of 5 evaluation episodes) of one tiny run."""
    kw = dict(TINY_KWARGS)
    size, n, cycles = kw.pop("size"), kw.pop("n_agents"), kw.pop("max_cycles")
    data = {
        "env": {"size": list(size), "n_agents": n, "max_cycles": cycles, "options": kw},
        "algo": algo,
        "seed": seed,
        "out": str(out),
        "train": {"episodes": EPISODES, "eval_episodes": 5, "eval_every": EPISODES},
        "algorithms": {algo: {"schedule": schedule}},
    }
    run = train(load_config("demo", overrides=data))
    with open(run / "eval.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    last = max(int(r["after_episode"]) for r in rows)
    return float(np.mean([float(r["coverage"]) for r in rows if int(r["after_episode"]) == last]))


def main(argv: list[str] | None = None) -> None:
    """Print each algorithm's per-seed coverage under both schedules."""
    torch.set_num_threads(1)
    algos = (argv if argv is not None else sys.argv[1:]) or ["qmix", "vdn"]
    with tempfile.TemporaryDirectory() as tmp:
        for algo in algos:
            for schedule in ("budget", "literal"):
                vals = [
                    coverage(algo, schedule, s, Path(tmp) / f"{algo}-{schedule}-{s}") for s in SEEDS
                ]
                print(f"{algo} {schedule}: " + "/".join(f"{v:.2f}" for v in vals), flush=True)


if __name__ == "__main__":
    main()
