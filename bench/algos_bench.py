"""Wall time of one run per algorithm on the demo preset, and the local executor's speed-up.

Cases:

* ``run/<algo>``: one run (train + evaluations + final recorded evaluation) of each algorithm on
  the demo preset (20x20x6 forest, 4 agents, 50 steps), with ``--episodes`` training episodes
  instead of the preset's 12 (default 4, for speed; the per-episode cost is what differs),
  after an untimed 1-episode warm-up run of the same algorithm.
  Peer: the uniform-random policy on the same runs (the cost of the environment and the episode
  loop alone); ratio = ours / peer.
* ``executor/local``: ``--runs`` runs (default 4) of ``--executor-algo`` (default vdn-snn, the
  costliest baseline, ``--executor-episodes`` 8 episodes each) through ``qnm-hw compare``'s local
  executor (spawned processes, default one per core) against the same runs one after another in
  this process (sequential executor); ratio = sequential / local = the speed-up. The local
  time includes starting the spawned workers (each imports torch: a few seconds).

Run: ``.venv/bin/python -m bench.algos_bench [--episodes 4] [--algos ...] [--runs 4]``
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import torch

from bench.common import save_result
from qnm_hw.core.config import load_config
from qnm_hw.core.errors import UserError
from qnm_hw.evaluation.compare.executors import make_executor
from qnm_hw.evaluation.compare.tasks import RunTask, run_task

ALGOS = ("random", "prior", "qmix", "vdn", "vdn-snn", "mappo", "maddpg", "hybrid")


def _task(algo: str, seed: int, episodes: int, root: Path) -> RunTask:
    out = root / algo / f"seed-{seed}"
    cfg = load_config(
        "demo",
        overrides={"algo": algo, "seed": seed, "out": str(out), "train": {"episodes": episodes}},
    )
    return RunTask(algo, seed, str(out), cfg.model_dump(mode="json"))


def _one_run(algo: str, episodes: int, root: Path) -> float:
    run_task(_task(algo, 1, 1, root / "warmup"))  # imports and first-call costs, not timed
    t0 = time.perf_counter()
    run_task(_task(algo, 0, episodes, root))
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=4, help="training episodes per run")
    ap.add_argument("--algos", default=",".join(ALGOS), help="comma-separated algorithms")
    ap.add_argument("--runs", type=int, default=4, help="runs in the executor comparison")
    ap.add_argument("--executor-algo", default="vdn-snn", help="algorithm of the executor runs")
    ap.add_argument("--executor-episodes", type=int, default=8, help="episodes of those runs")
    ap.add_argument("--jobs", type=int, default=None, help="local executor processes")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        peer = _one_run("random", args.episodes, root / "peer")
        for algo in [a for a in args.algos.split(",") if a]:
            try:
                ours = _one_run(algo, args.episodes, root / "algos")
            except UserError as err:  # e.g. the hybrid's backends are not set up here
                print(f"run/{algo:8s} skipped: {err}")
                rows.append(
                    {
                        "case": f"run/{algo}",
                        "ours": None,
                        "peer": peer,
                        "peer_name": "random policy (env + loop only)",
                        "ratio": None,
                        "unit": "s",
                        "skipped": str(err),
                    }
                )
                continue
            rows.append(
                {
                    "case": f"run/{algo}",
                    "ours": ours,
                    "peer": peer,
                    "peer_name": "random policy (env + loop only)",
                    "ratio": peer / ours,  # peer time / our time, as in every bench
                    "unit": "s",
                }
            )
            print(f"run/{algo:8s} {ours:8.2f} s   (random {peer:.2f} s, x{ours / peer:.1f})")

        def tasks(where: str) -> list[RunTask]:
            return [
                _task(args.executor_algo, k, args.executor_episodes, root / where)
                for k in range(args.runs)
            ]

        t0 = time.perf_counter()
        make_executor("sequential").map(run_task, tasks("seq"))
        seq = time.perf_counter() - t0
        local = make_executor("local", args.jobs)
        t0 = time.perf_counter()
        outcomes = local.map(run_task, tasks("local"))
        par = time.perf_counter() - t0
        assert all(o.error is None for o in outcomes), [o.error for o in outcomes]
    rows.append(
        {
            "case": f"executor/local ({args.runs} x {args.executor_algo}, {local.jobs} jobs)",
            "ours": par,
            "peer": seq,
            "peer_name": "sequential, one process",
            "ratio": seq / par,
            "unit": "s",
        }
    )
    print(
        f"executor local {par:.2f} s vs sequential {seq:.2f} s: speed-up x{seq / par:.2f} "
        f"on {local.jobs} processes ({os.cpu_count()} cores)"
    )
    save_result(
        "algos",
        rows,
        episodes=args.episodes,
        preset="demo",
        executor_runs=args.runs,
        executor_episodes=args.executor_episodes,
        note="wall times on a shared machine; ratio of executor row = speed-up",
    )


if __name__ == "__main__":
    main()
