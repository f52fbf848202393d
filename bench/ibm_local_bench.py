"""IBM's local testing mode (``ibm-local``, FakeTorino) against ``aer-noisy``, per planner call.

One planner call is what the hybrid's quantum worker runs every ``replan_every`` steps:
``planner.sample(obs, backend, shots, mitigation)`` for all agents, as one job, with the
mitigation each profile's calibration record recommends (``mitigation = "auto"``). Both profiles
are loaded in the same process; their calls alternate for ``--repeats`` rounds after a warm-up
call each (so the machine's load hits both alike), and each side's median wall and process CPU
time (all threads) is kept. The observations are the preset's own environment's, at reset.

The old way, in the same run: the runtime's default local mode, which builds its simulator
from the fake device (``AerSamplerV2.from_backend``) for every job. The same backend object runs
it with its :class:`~qnm_hw.hardware.quantum.ibm_runtime.LocalSimulator` switched off, which is
what ``ibm-local`` did before (``--old-repeats`` rounds; 0 skips it: about 10 s of CPU a call).

Goal: ibm-local within 3x of aer-noisy per planner call (ratio aer-noisy / ibm-local >= 1/3).

Usage: ``.venv/bin/python -m bench.ibm_local_bench [--preset demo] [--repeats 15]
[--old-repeats 2]``; writes ``bench/results/ibm_local.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from typing import Any

import torch

from bench.common import interleaved_ms, save_result
from qnm_hw.calibration.recommend import recommend
from qnm_hw.core.config import load_config
from qnm_hw.hardware.quantum import QuantumBackend, load_backend
from qnm_hw.hybrid.planner import make_planner
from qnm_hw.runs.driver import make_env

PROFILES = ("ibm-local", "aer-noisy")
GOAL = 3.0


def planner_call(preset: str) -> tuple[Any, dict[str, Any]]:
    """The preset's planner, its environment's observations at reset, and its settings."""
    cfg = load_config(preset)
    env = make_env(cfg)
    env.reset(seed=cfg.seed)
    obs = env.observe_all()
    env.close()
    q = cfg.quantum
    planner = make_planner(q.planner, n_agents=cfg.env.n_agents, depth=q.depth, shots=q.shots)
    inp = planner.prepare(obs)
    return (planner, inp), {"preset": preset, "n_agents": cfg.env.n_agents, "shots": q.shots}


def caller(planner: Any, inp: Any, backend: QuantumBackend, shots: int) -> Callable[[], Any]:
    """One planner call on ``backend`` with its recommended mitigation."""
    stack = recommend(backend, shots)
    return lambda: planner.sample(inp, backend, shots, mitigation=stack)


def measure(preset: str, repeats: int, old_repeats: int) -> dict[str, Any]:
    """Every figure of the bench (see the module docstring)."""
    torch.set_num_threads(1)
    (planner, inp), settings = planner_call(preset)
    shots = settings["shots"]
    backends, calls, first = {}, {}, {}
    for name in PROFILES:
        start = time.perf_counter()
        backends[name] = load_backend(name)
        loaded = time.perf_counter()
        calls[name] = caller(planner, inp, backends[name], shots)
        calls[name]()  # compile (and, on ibm-local, the noise model of the qubits it uses)
        first[name] = {"load_s": loaded - start, "first_call_s": time.perf_counter() - loaded}
    timed = interleaved_ms(calls, repeats, warmup=1)
    out: dict[str, Any] = {**settings, "first_use": first, "per_call_ms": timed}
    out["mitigation"] = {n: recommend(b, shots).names for n, b in backends.items()}
    ibm = backends["ibm-local"]
    out["qubits_simulated"] = sorted(ibm.local.covered)
    if old_repeats:
        local, ibm.local = ibm.local, None  # the runtime's default: a simulator per job
        try:
            old = interleaved_ms({"old": calls["ibm-local"]}, old_repeats, warmup=1)["old"]
        finally:
            ibm.local = local
        out["per_call_ms"]["ibm-local before"] = old
    return out


def rows(fig: dict[str, Any]) -> list[dict[str, Any]]:
    """Wall and CPU rows: ibm-local against aer-noisy, and against the old local mode."""
    t = fig["per_call_ms"]
    case = f"planner call, {fig['preset']} ({fig['n_agents']} agents, {fig['shots']} shots)"
    out = []
    for clock, unit in (("wall", "ms"), ("cpu", "ms CPU")):
        out.append(
            {
                "case": f"{case}: ibm-local vs aer-noisy",
                "ours": t["ibm-local"][clock],
                "peer": t["aer-noisy"][clock],
                "peer_name": "aer-noisy",
                "ratio": t["aer-noisy"][clock] / t["ibm-local"][clock],
                "unit": unit,
                "goal": f"ibm-local <= {GOAL:g}x aer-noisy (ratio >= {1 / GOAL:.2f})",
            }
        )
        if "ibm-local before" in t:
            out.append(
                {
                    "case": f"{case}: ibm-local vs its old local mode",
                    "ours": t["ibm-local"][clock],
                    "peer": t["ibm-local before"][clock],
                    "peer_name": "runtime's simulator per job",
                    "ratio": t["ibm-local before"][clock] / t["ibm-local"][clock],
                    "unit": unit,
                    "goal": "",
                }
            )
    return out


def main(argv: list[str] | None = None) -> None:
    """Measure, print and save ``bench/results/ibm_local.json``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="demo", help="the run preset whose planner is timed")
    ap.add_argument("--repeats", type=int, default=15, help="alternating rounds")
    ap.add_argument("--old-repeats", type=int, default=2, help="rounds of the old way (0: skip)")
    args = ap.parse_args([] if argv is None else argv)
    if args.repeats < 1 or args.old_repeats < 0:
        ap.error("--repeats must be at least 1 and --old-repeats at least 0")
    fig = measure(args.preset, args.repeats, args.old_repeats)
    t = fig["per_call_ms"]
    for name, clocks in t.items():
        print(f"{name}: {clocks['wall']:.1f} ms per planner call (CPU {clocks['cpu']:.1f} ms)")
    for clock in ("wall", "cpu"):
        x = t["ibm-local"][clock] / t["aer-noisy"][clock]
        verdict = "within" if x <= GOAL else "NOT within"
        print(f"ibm-local / aer-noisy ({clock}): {x:.2f}x, {verdict} the {GOAL:g}x goal")
    command = (
        f"python -m bench.ibm_local_bench --preset {args.preset} --repeats {args.repeats} "
        f"--old-repeats {args.old_repeats}"
    )
    save_result(
        "ibm_local",
        rows(fig),
        figures=fig,
        command=command,
        statistic="median of alternating calls (wall and process CPU time, all threads)",
    )


if __name__ == "__main__":
    main(sys.argv[1:])
