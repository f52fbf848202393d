"""The fused training window against autograd through every step, in one process (issue 38, item 2).

:class:`~qnm_hw.hardware.neuromorphic.dynamics.FusedLIFWindow` runs a training window's
forward without a graph and its backward written out, to the same bits as autograd through
the stepped window (:func:`~qnm_hw.hardware.neuromorphic.dynamics.run_window_stepped`, the
reference, which the peer side gets by putting it in place of ``run_window``). Both sides run
in this process, alternating, so the shared machine's load hits them alike.

* **The update alone**: a paper-preset learner of each spiking row (the hybrid's spiking DQN,
  one batch of 32 rows through 45 inputs; VDN+SNN's agent network, 32 joint steps x 10 agents
  = 320 rows, the online and target windows of double Q) on a replay of 200 random steps;
  median CPU and wall ms of an update, interleaved. After as many updates on each side every
  tensor (weights, readout, optimiser moments) is compared: ``identical``.
* **Training** (``--episodes E``, 0 to skip): ``qnm-hw train``'s loop on the paper preset for
  E episodes (the hybrid's demonstrations cut to one episode and 100 pre-training updates),
  once per side per round (alternating order, after one warm-up run that neither side counts),
  CPU and wall seconds; each side's
  ``metrics.csv`` and ``eval.csv`` compared (wall-clock columns aside).

* **Block products** (not used by the window): the synapse product on the whole fused matrix
  against the same product on its non-zero block, time and whether the bits agree.

Usage: ``python -m bench.fused_window_bench [--repeats 30] [--episodes 2] [--rounds 2]``; prints
the table and writes ``bench/results/fused_window.json``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import torch

from bench.common import interleaved_ms, save_result
from bench.seedbatch_bench import paper_config, same_runs, tensors, update, update_learner
from qnm_hw.hardware.neuromorphic import dynamics as dyn
from qnm_hw.runs.driver import train

FUSED = dyn.run_window


def _side(fused: bool) -> None:
    """Put the fused window (ours) or the stepped reference (the peer) in place."""
    dyn.run_window = FUSED if fused else dyn.run_window_stepped


def _learner(algo: str, root: Path) -> tuple[Any, Callable[[], Any], Callable[[], dict]]:
    """A paper-preset learner with 200 random steps of replay: (learner, update, tensors)."""
    learner = update_learner(algo, 0, root / f"{algo}-updates")
    return learner, partial(update, learner), partial(tensors, learner)


def update_costs(algo: str, root: Path, repeats: int) -> dict[str, Any]:
    """One update of ``algo``'s learner, fused against stepped; identical tensors at the end."""
    sides = {name: _learner(algo, root) for name in ("fused", "stepped")}

    def call(name: str) -> Callable[[], Any]:
        return lambda: (_side(name == "fused"), sides[name][1]())

    try:
        ms = interleaved_ms({name: call(name) for name in sides}, repeats)
    finally:
        _side(True)
    a, b = (sides[name][2]() for name in ("fused", "stepped"))
    identical = a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    for learner, _, _ in sides.values():
        learner.close()
    return {
        "algo": algo,
        "updates": repeats + 1,
        "fused_ms": ms["fused"],
        "stepped_ms": ms["stepped"],
        "cpu_ratio": ms["stepped"]["cpu"] / ms["fused"]["cpu"],
        "identical": identical,
    }


def training(algo: str, episodes: int, rounds: int, root: Path) -> dict[str, Any]:
    """``episodes`` paper-preset training episodes per side per round, alternating."""
    times: dict[str, list[dict[str, float]]] = {"fused": [], "stepped": []}
    identical = True
    train(paper_config(algo, 99, root / f"{algo}-warm-up", 1))  # a process's first run pays
    try:  # its lazy imports and caches: not a side's cost
        for r in range(rounds):
            order = ("fused", "stepped") if r % 2 == 0 else ("stepped", "fused")
            configs = {s: paper_config(algo, 0, root / f"{algo}-{r}-{s}", episodes) for s in order}
            for s in order:
                _side(s == "fused")
                w, c = time.perf_counter(), time.process_time()
                train(configs[s])
                times[s].append({"wall": time.perf_counter() - w, "cpu": time.process_time() - c})
            identical = identical and same_runs([configs["fused"]], [configs["stepped"]])
    finally:
        _side(True)
    med = {
        s: {k: statistics.median(t[k] for t in ts) for k in ("wall", "cpu")}
        for s, ts in times.items()
    }
    return {
        "algo": algo,
        "episodes": episodes,
        "rounds": rounds,
        "fused_s": med["fused"],
        "stepped_s": med["stepped"],
        "cpu_ratio": med["stepped"]["cpu"] / med["fused"]["cpu"],
        "wall_ratio": med["stepped"]["wall"] / med["fused"]["wall"],
        "identical": identical,
    }


def block_products(repeats: int) -> list[dict[str, Any]]:
    """The window's synapse product on the whole fused matrix against its non-zero block.

    At the paper's sizes (128 hidden, 80 output, 18 guard lanes; 32 and 320 rows, 30% of
    lanes spiking): median wall us of ``addmm(base, s, M)`` and of the same product restricted
    to the hidden and guard rows and the output columns (the only non-zero block), and whether
    the two give the same bits (over 50 random draws).
    """
    n_h, n_o, n_g = 128, 80, 18
    N, out = n_h + n_o + n_g, slice(n_h, n_h + n_o)
    g = torch.Generator().manual_seed(0)
    W = torch.randn(n_h + n_g, n_o, generator=g)
    M = torch.zeros(N, N)
    M[:n_h, out], M[n_h + n_o :, out] = W[:n_h], W[n_h:]
    rows = []
    for B in (32, 320):
        same = True
        for _ in range(50):
            s = (torch.rand(B, N, generator=g) < 0.3).float()
            base = torch.randn(B, N, generator=g)
            blocks = torch.cat([s[:, :n_h], s[:, n_h + n_o :]], 1)
            whole = torch.addmm(base, s, M)[:, out]
            same &= torch.equal(whole, torch.addmm(base[:, out], blocks, W))
        fns = {
            "whole": partial(torch.addmm, base, s, M),
            "blocks": partial(torch.addmm, base[:, out], blocks, W),
        }
        us = {k: 1e3 * v["wall"] for k, v in interleaved_ms(fns, repeats * 50).items()}
        rows.append(
            {"rows": B, "whole_us": us["whole"], "blocks_us": us["blocks"], "identical": same}
        )
    return rows


def _row(case: str, ours: float, peer: float, unit: str) -> dict[str, Any]:
    return {
        "case": case,
        "ours": ours,
        "peer": peer,
        "peer_name": "stepped window (autograd through every step)",
        "ratio": peer / ours,
        "unit": unit,
    }


def summary_rows(updates: list[dict], runs: list[dict]) -> list[dict[str, Any]]:
    """Benchmark rows: fused (ours) against stepped (peer)."""
    rows = [
        _row(
            f"{u['algo']} update, paper preset ({u['updates']} updates, identical: "
            f"{u['identical']})",
            u["fused_ms"]["cpu"],
            u["stepped_ms"]["cpu"],
            "CPU ms",
        )
        for u in updates
    ]
    for r in runs:
        case = (
            f"{r['algo']} training, paper preset, {r['episodes']} episodes "
            f"(identical: {r['identical']})"
        )
        rows.append(_row(f"{case}, CPU", r["fused_s"]["cpu"], r["stepped_s"]["cpu"], "CPU s"))
        rows.append(_row(f"{case}, wall", r["fused_s"]["wall"], r["stepped_s"]["wall"], "s"))
    return rows


def main(argv: list[str] | None = None) -> None:
    """Measure, print, save."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algos", default="hybrid,vdn-snn")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args(argv)
    load_start = round(os.getloadavg()[0], 2)
    updates, runs = [], []
    with tempfile.TemporaryDirectory(prefix="fused-window-") as tmp:
        for algo in [a for a in args.algos.split(",") if a]:
            up = update_costs(algo, Path(tmp), args.repeats)
            updates.append(up)
            print(
                f"{algo} update: CPU ms fused {up['fused_ms']['cpu']:.2f}, stepped "
                f"{up['stepped_ms']['cpu']:.2f}; {up['cpu_ratio']:.2f}x; "
                f"identical {up['identical']}"
            )
            if args.episodes:
                run = training(algo, args.episodes, args.rounds, Path(tmp))
                runs.append(run)
                print(
                    f"{algo} training ({args.episodes} episodes): CPU s fused "
                    f"{run['fused_s']['cpu']:.1f}, stepped {run['stepped_s']['cpu']:.1f}; "
                    f"{run['cpu_ratio']:.2f}x CPU, {run['wall_ratio']:.2f}x wall; identical "
                    f"{run['identical']}"
                )
    command = " ".join(["python -m bench.fused_window_bench", *(argv or sys.argv[1:])])
    load = {"start": load_start, "end": round(os.getloadavg()[0], 2)}
    products = block_products(args.repeats)
    for p in products:
        print(
            f"synapse product, {p['rows']} rows: whole {p['whole_us']:.1f} us, non-zero block "
            f"{p['blocks_us']:.1f} us; identical {p['identical']}"
        )
    path = save_result(
        "fused_window",
        summary_rows(updates, runs),
        block_products=products,
        updates=updates,
        runs=runs,
        command=command,
        load_1min=load,
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
