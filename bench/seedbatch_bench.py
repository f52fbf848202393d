"""Seed batches against solo runs of the same seeds, in one process (issue 38, item 1).

For each algorithm (default ``vdn-snn`` and its dense twin ``vdn-dqn``) and each batch size S
(default 1 and 4), the paper preset (10 agents, 40x40x10 forest, nengo-cpu decisions) trains
seeds ``0 .. S-1`` for ``--episodes`` episodes twice in this process: **solo**, one
:func:`~qnm_hw.runs.driver.train` after the other (what a sweep's worker does with S runs),
and **batched**, the same S runs in lockstep with their updates stacked
(:mod:`qnm_hw.core.lockstep`, what ``compare --seed-batch S`` runs), in alternating order over
``--rounds`` rounds (the machine is shared: both see the same load). Figures: wall and process
CPU seconds (all threads) per seed, each side's median over the rounds, and the ratio
solo / batched. Evaluation is cut to what training needs (``eval_episodes = 1`` after the last
episode), as in :mod:`bench.speedup_bench`; start-up (building the Nengo simulators) counts,
after one warm-up run of each algorithm (a process's first run pays its lazy imports).

Each batched run's ``metrics.csv`` and ``eval.csv`` are compared with its solo run's (wall-clock
columns aside): ``identical`` says whether every seed matched.

Where a step's time goes for one seed (``--parts``, default on for vdn-snn): the median process
CPU ms of one decision on the nengo-cpu runner (one Nengo simulator per seed: a seed batch does
not stack it), one learning update and one environment step, after a warm-up episode.

Usage: ``python -m bench.seedbatch_bench [--algos vdn-snn,vdn-dqn] [--sizes 1,4]
[--episodes 3] [--rounds 1]``; prints the table and writes ``bench/results/seedbatch.json``.
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import sys
import tempfile
import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import interleaved_ms, save_result
from qnm_hw.core.config import RunConfig, load_config
from qnm_hw.core.lockstep import Lockstep, Member
from qnm_hw.runs.driver import env_spec, episode_seed, make_algorithm, make_env, run_episode, train

WALL = ("_time_s", "_latency_ms")


def paper_config(algo: str, seed: int, out: Path, episodes: int) -> RunConfig:
    """The paper preset for ``algo`` and ``seed``, ``episodes`` long, one evaluation episode."""
    train_over = {"episodes": episodes, "eval_every": episodes, "eval_episodes": 1}
    over = {"algo": algo, "seed": seed, "out": str(out), "train": train_over}
    return load_config("paper", overrides=over)


def _member(config: RunConfig, member: Member) -> Path:
    return train(config, seed_batch=member)


def timed_side(configs: list[RunConfig], batched: bool) -> dict[str, float]:
    """Train every config, solo one after the other or as one seed batch; wall and CPU s."""
    w, c = time.perf_counter(), time.process_time()
    if batched:
        ends = Lockstep().run([partial(_member, cfg) for cfg in configs])
        for end in ends:
            if end.error is not None:
                raise end.error
    else:
        for cfg in configs:
            train(cfg)
    return {"wall_s": time.perf_counter() - w, "cpu_s": time.process_time() - c}


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return [{k: v for k, v in r.items() if not k.endswith(WALL)} for r in csv.DictReader(fh)]


def same_runs(a: list[RunConfig], b: list[RunConfig]) -> bool:
    """Whether each pair of runs wrote the same metrics and evaluations (wall clock aside)."""
    return all(
        _rows(Path(x.out) / name) == _rows(Path(y.out) / name)
        for x, y in zip(a, b, strict=True)
        for name in ("metrics.csv", "eval.csv")
    )


def measure(algo: str, size: int, episodes: int, rounds: int, root: Path) -> dict[str, Any]:
    """Solo and batched sides of ``size`` seeds of ``algo``, alternating over ``rounds``."""
    sides: dict[str, list[dict[str, float]]] = {"solo": [], "batched": []}
    identical = True
    for r in range(rounds):
        order = ("solo", "batched") if r % 2 == 0 else ("batched", "solo")
        configs = {
            side: [
                paper_config(algo, k, root / f"{algo}-{size}-{r}-{side}-{k}", episodes)
                for k in range(size)
            ]
            for side in order
        }
        for side in order:
            sides[side].append(timed_side(configs[side], side == "batched"))
        identical = identical and same_runs(configs["solo"], configs["batched"])
    med = {
        side: {k: statistics.median(t[k] for t in times) / size for k in ("wall_s", "cpu_s")}
        for side, times in sides.items()
    }
    return {
        "algo": algo,
        "seeds": size,
        "episodes": episodes,
        "solo_wall_s_per_seed": med["solo"]["wall_s"],
        "batched_wall_s_per_seed": med["batched"]["wall_s"],
        "solo_cpu_s_per_seed": med["solo"]["cpu_s"],
        "batched_cpu_s_per_seed": med["batched"]["cpu_s"],
        "wall_ratio": med["solo"]["wall_s"] / med["batched"]["wall_s"],
        "cpu_ratio": med["solo"]["cpu_s"] / med["batched"]["cpu_s"],
        "identical": identical,
    }


def step_parts(algo: str, root: Path, repeats: int) -> dict[str, dict[str, float]]:
    """One seed's decision, update and environment step (median CPU and wall ms of a call)."""
    config = paper_config(algo, 0, root / f"{algo}-parts", 2)
    env = make_env(config)
    learner = make_algorithm(config, env_spec(env))
    try:
        run_episode(env, learner, seed=episode_seed(0, 0), episode=0, explore=True, learn=True)
        env.reset(seed=episode_seed(0, 1))
        obs = env.observe_all()
        actions = np.zeros(len(obs), np.int64)
        fns = {
            "decision": lambda: learner.act(obs, explore=True),
            "update": learner.update,
            "env step": lambda: env.step_array(actions),
        }
        return interleaved_ms(fns, repeats)
    finally:
        learner.close()
        env.close()


def main(argv: list[str] | None = None) -> None:
    """Measure, print, save."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algos", default="vdn-snn,vdn-dqn")
    ap.add_argument("--sizes", default="1,4")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--part-repeats", type=int, default=20)
    args = ap.parse_args(argv)
    algos = [a for a in args.algos.split(",") if a]
    sizes = [int(s) for s in args.sizes.split(",") if s]
    rows, parts = [], {}
    load_start = round(os.getloadavg()[0], 2)
    with tempfile.TemporaryDirectory(prefix="seedbatch-") as tmp:
        for algo in algos:  # warm-up: the first run of a process pays lazy imports and inits
            train(paper_config(algo, 99, Path(tmp) / f"{algo}-warm-up", 1))
        for algo in algos:
            if algo == "vdn-snn":
                parts[algo] = step_parts(algo, Path(tmp), args.part_repeats)
                print(algo, "per call (ms):", parts[algo])
            for size in sizes:
                row = measure(algo, size, args.episodes, args.rounds, Path(tmp))
                rows.append(row)
                print(
                    f"{algo} S={size}: per seed solo {row['solo_wall_s_per_seed']:.1f} s wall "
                    f"{row['solo_cpu_s_per_seed']:.1f} s CPU, batched "
                    f"{row['batched_wall_s_per_seed']:.1f} s wall "
                    f"{row['batched_cpu_s_per_seed']:.1f} s CPU; ratio wall "
                    f"{row['wall_ratio']:.2f}x CPU {row['cpu_ratio']:.2f}x; identical "
                    f"{row['identical']}"
                )
    command = " ".join(["python -m bench.seedbatch_bench", *(argv or sys.argv[1:])])
    load = {"start": load_start, "end": round(os.getloadavg()[0], 2)}
    path = save_result("seedbatch", rows, parts=parts, command=command, load_1min=load)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
