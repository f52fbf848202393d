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

The learning update alone (what the prototype of issue 38 measured): ``S`` paper-preset learners'
solo updates against one stacked update (:meth:`~qnm_hw.algorithms.vdn.VDN.stacked_update`),
on replays of random joint steps, median CPU and wall ms per seed in alternating rounds; after
as many updates on each side, ``identical`` says whether every tensor of every seed (weights,
targets, optimiser moments) is equal.

Where a step's time goes for one seed (``--parts``, default on for vdn-snn): the median process
CPU ms of one decision on the nengo-cpu runner (one Nengo simulator per seed: a seed batch does
not stack it), one learning update and one environment step, after a warm-up episode.

``--algos hybrid``: the hybrid's spiking DQN (:meth:`~qnm_hw.spiking.learner.SpikingDQN.
stacked_update`), its runs with one demonstration episode and 100 pre-training updates (the
paper's 10 and 1,000 would leave a short run without RL).

Usage: ``python -m bench.seedbatch_bench [--algos vdn-snn,vdn-dqn] [--sizes 1,4]
[--episodes 3] [--rounds 1] [--result NAME]``; prints the table and writes
``bench/results/seedbatch.json`` (or ``NAME.json``).
``--updates-only --update-repeats 199``: the update alone over 200 updates per side, every
tensor compared at the end (``bench/results/seedbatch_updates.json``).
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bench.common import interleaved_ms, save_result
from qnm_hw.algorithms.base import Transition
from qnm_hw.core.config import RunConfig, load_config
from qnm_hw.core.lockstep import Lockstep, Member
from qnm_hw.hybrid.algorithm import HybridCTDE
from qnm_hw.runs.driver import env_spec, episode_seed, make_algorithm, make_env, run_episode, train
from qnm_hw.spiking.learner import SpikingDQN

WALL = ("_time_s", "_latency_ms")


def paper_config(algo: str, seed: int, out: Path, episodes: int) -> RunConfig:
    """The paper preset for ``algo`` and ``seed``, ``episodes`` long, one evaluation episode.

    The hybrid's demonstrations are cut to one episode and 100 pre-training updates (the
    paper's 10 and 1,000 would leave a short run without RL).
    """
    train_over = {"episodes": episodes, "eval_every": episodes, "eval_episodes": 1}
    over: dict[str, Any] = {"algo": algo, "seed": seed, "out": str(out), "train": train_over}
    if algo == "hybrid":
        over["neuro"] = {"demo_episodes": 1, "pretrain_updates": 100}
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


def _random_transitions(learner: Any, seed: int, rows: int) -> None:
    """Fill ``learner``'s replay with ``rows`` random joint steps of the right shapes."""
    r, sp = np.random.default_rng(seed), learner.spec
    n = sp.n_agents
    if isinstance(learner, HybridCTDE):  # the hybrid's replay is its spiking DQN's
        dqn, width = learner.dqn, learner.dqn.config.n_in
        for _ in range(rows):
            obs, nxt = r.random((n, width), np.float32), r.random((n, width), np.float32)
            rewards = r.standard_normal(n).astype(np.float32)
            dqn.observe(obs, r.integers(0, sp.n_actions, n), rewards, nxt, np.zeros(n, np.float32))
        return
    for _ in range(rows):
        learner.replay.add(
            Transition(
                obs=r.random((n, sp.obs_dim), dtype=np.float32),
                state=r.random(sp.state_dim, dtype=np.float32),
                actions=r.integers(0, sp.n_actions, n),
                rewards=r.standard_normal(n).astype(np.float32),
                costs=np.zeros(n),
                next_obs=r.random((n, sp.obs_dim), dtype=np.float32),
                next_state=r.random(sp.state_dim, dtype=np.float32),
                terminated=r.random(n) < 0.05,
                truncated=np.zeros(n, bool),
                alive=np.ones(n, bool),
            )
        )


def update_learner(algo: str, seed: int, out: Path) -> Any:
    """A paper-preset learner of ``algo`` (torch-lif runner: an update never touches it) with
    200 random joint steps in its replay, for timing its updates alone."""
    config = paper_config(algo, seed, out, 1).updated({"neuro": {"backend": "torch-lif"}})
    env = make_env(config)
    learner = make_algorithm(config, env_spec(env))
    env.close()
    _random_transitions(learner, seed, 200)
    return learner


def update(learner: Any) -> Any:
    """One learning update alone (the hybrid's is its spiking DQN's)."""
    return learner.dqn.update() if isinstance(learner, HybridCTDE) else learner.update()


def _stacked(sides: dict[str, list[Any]]) -> Callable[[], Any]:
    """One stacked update of the stacked side's learners (each drawing its own minibatch)."""
    learners = sides["stacked"]
    if isinstance(learners[0], HybridCTDE):
        dqns = [a.dqn for a in learners]
        return lambda: SpikingDQN.stacked_update([(d, d._minibatch(False)) for d in dqns])
    return lambda: type(learners[0]).stacked_update(learners)


def tensors(learner: Any) -> dict[str, torch.Tensor]:
    """Every tensor of a learner's state (the hybrid's: its spiking DQN's)."""
    if isinstance(learner, HybridCTDE):
        return learner.dqn.state_dict()[0]
    return learner._torch_state().tensors()


def update_costs(algo: str, size: int, root: Path, repeats: int) -> dict[str, Any]:
    """The learning update alone: ``size`` seeds' solo updates against one stacked update.

    Paper-preset learners (torch-lif runners: the update never touches them) with 200 random
    joint steps in each replay; median CPU and wall ms per seed, in alternating rounds.
    """
    sides = {
        side: [update_learner(algo, k, root / f"{algo}-updates") for k in range(size)]
        for side in ("solo", "stacked")
    }
    fns = {"solo": lambda: [update(a) for a in sides["solo"]], "stacked": _stacked(sides)}
    ms = interleaved_ms(fns, repeats)
    identical = all(  # as many updates on each side: every tensor of every seed equal
        all(torch.equal(t[k], u[k]) for k in t)
        for t, u in (
            (tensors(a), tensors(b)) for a, b in zip(sides["solo"], sides["stacked"], strict=True)
        )
    )
    for learners in sides.values():
        for a in learners:
            a.close()
    per_seed = {side: {k: v / size for k, v in t.items()} for side, t in ms.items()}
    return {
        "algo": algo,
        "seeds": size,
        "solo_ms_per_seed": per_seed["solo"],
        "stacked_ms_per_seed": per_seed["stacked"],
        "cpu_ratio": per_seed["solo"]["cpu"] / per_seed["stacked"]["cpu"],
        "updates": repeats + 1,
        "identical": identical,
    }


def summary_rows(runs: list[dict[str, Any]], updates: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows of the benchmark summary (case, ours, peer, ratio, unit): batched vs solo."""
    rows = []
    for u in updates:
        case = f"{u['algo']} update alone, paper preset, S={u['seeds']}: CPU per seed, stacked"
        if "identical" in u:
            case += f" ({u['updates']} updates, identical: {u['identical']})"
        ours, solo = u["stacked_ms_per_seed"]["cpu"], u["solo_ms_per_seed"]["cpu"]
        rows.append(_row(case, ours, solo, "CPU ms"))
    for r in runs:
        case = (
            f"{r['algo']} paper preset, {r['episodes']} episodes, S={r['seeds']}: per seed, batched"
        )
        same = f" (identical: {r['identical']})"
        rows.append(
            _row(
                f"{case}, CPU{same}", r["batched_cpu_s_per_seed"], r["solo_cpu_s_per_seed"], "CPU s"
            )
        )
        rows.append(
            _row(
                f"{case}, wall{same}", r["batched_wall_s_per_seed"], r["solo_wall_s_per_seed"], "s"
            )
        )
    return rows


def _row(case: str, ours: float, solo: float, unit: str) -> dict[str, Any]:
    return {
        "case": case,
        "ours": ours,
        "peer": solo,
        "peer_name": "solo",
        "ratio": solo / ours,
        "unit": unit,
    }


def main(argv: list[str] | None = None) -> None:
    """Measure, print, save."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algos", default="vdn-snn,vdn-dqn")
    ap.add_argument("--sizes", default="1,4")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--part-repeats", type=int, default=20)
    ap.add_argument("--update-repeats", type=int, default=20)
    ap.add_argument(
        "--updates-only",
        action="store_true",
        help="only the update alone (writes bench/results/seedbatch_updates.json)",
    )
    ap.add_argument(
        "--result", default=None, help="results file name (default: seedbatch or seedbatch_updates)"
    )
    args = ap.parse_args(argv)
    algos = [a for a in args.algos.split(",") if a]
    sizes = [int(s) for s in args.sizes.split(",") if s]
    runs, parts, updates = [], {}, []
    load_start = round(os.getloadavg()[0], 2)
    with tempfile.TemporaryDirectory(prefix="seedbatch-") as tmp:
        for algo in [] if args.updates_only else algos:  # warm-up: a process's first run pays
            train(paper_config(algo, 99, Path(tmp) / f"{algo}-warm-up", 1))  # lazy imports
        for algo in algos:
            if algo == "vdn-snn" and not args.updates_only:
                parts[algo] = step_parts(algo, Path(tmp), args.part_repeats)
                print(algo, "per call (ms):", parts[algo])
            for size in sizes:
                up = update_costs(algo, size, Path(tmp), args.update_repeats)
                updates.append(up)
                print(
                    f"{algo} S={size} update alone: CPU ms per seed solo "
                    f"{up['solo_ms_per_seed']['cpu']:.2f}, stacked "
                    f"{up['stacked_ms_per_seed']['cpu']:.2f}; ratio {up['cpu_ratio']:.2f}x; "
                    f"{up['updates']} updates identical {up['identical']}"
                )
                if args.updates_only:
                    continue
                row = measure(algo, size, args.episodes, args.rounds, Path(tmp))
                runs.append(row)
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
    name = args.result or ("seedbatch_updates" if args.updates_only else "seedbatch")
    rows = summary_rows(runs, updates)
    path = save_result(
        name, rows, runs=runs, updates=updates, parts=parts, command=command, load_1min=load
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
