"""Per-agent cost of every part of a paper-preset step, at fleets of 10, 100 and 1,000 agents.

For each fleet size N the paper preset's hybrid (aer-noisy with its mitigation, nengo-cpu) is
built in the paper's forest per agent (a square ``40 sqrt(N / 10)`` cells wide, 10 high, 8
dynamic obstacles per 10 agents: docs/fleets.md), plays ``--warmup`` steps so the replay holds
batches, then each part of a step is timed on the same observations: the median process CPU
time of one call over ``--repeats`` calls after one warm-up call (all threads count), times its
calls per step (the plans every ``replan_every`` = 5 steps, the REINFORCE step once per plan
segment), and that per agent (ms per step / N), with its ratio to N = 100's.

The three parts changed for fleets are also timed the old way in the same process, first
(right after the build, as in a run) and in alternating rounds: the REINFORCE step with one
engine call for every agent's shifted circuits (``shift_chunk = None``), the loihi-twin
decision with one window call for the whole fleet, and the nengo-cpu weight sync from tiled
temporaries of the whole fleet's weights (:func:`tiled_sync`), with the system time and the
minor page faults of a call (much of the old way's extra time: glibc hands blocks of tens of
MiB back to the kernel and faults them in again on the next call, as far as what the process
allocated before lets it, so each fleet size is measured in a process of its own).
The DQN update is timed at the paper's batch (32 rows, the step's cost) and, last, with
``[train] replay_ratio = 3.2`` (3.2 N rows: the paper's sampling of each transition kept).

Usage: ``python -m bench.fleet_bench [--agents 10,100,1000] [--repeats 5] [--warmup 6]``;
prints the table, writes ``bench/results/fleet.json`` and the table of docs/fleets.md between
its ``fleet:begin`` / ``fleet:end`` markers.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse

from bench.common import RESULTS, machine, measured, median_time
from bench.modules_bench import _EnvSteps, warm_up
from qnm_hw.core.atomic import write_bytes_atomic, write_json_atomic
from qnm_hw.core.config import TrainConfig, load_config
from qnm_hw.hardware import neuromorphic
from qnm_hw.hardware.neuromorphic import torch_lif
from qnm_hw.hardware.neuromorphic.backend import Runner
from qnm_hw.hardware.neuromorphic.nengo_cpu import _writable
from qnm_hw.hardware.neuromorphic.nengo_net import block_data, transforms
from qnm_hw.hybrid.plans import plan_costs, plan_features, plan_prior
from qnm_hw.runs.driver import env_spec, make_algorithm, make_env
from qnm_hw.spiking.learner import SpikingDQN

DOC = Path(__file__).resolve().parents[1] / "docs" / "fleets.md"
BEGIN, END = "<!-- fleet:begin -->", "<!-- fleet:end -->"
#: The replay ratio that keeps the paper's sampling: 32 rows per step over 10 agents.
PAPER_RATIO = 3.2


def fleet_overrides(n: int) -> dict[str, Any]:
    """The paper's forest per agent for ``n`` agents (docs/fleets.md): ``[env]`` overrides."""
    side = round(40 * math.sqrt(n / 10))
    return {
        "env": {
            "n_agents": n,
            "size": [side, side, 10],
            "options": {"n_dynamic_obstacles": max(1, round(0.8 * n))},
        }
    }


class _Fleet:
    """The paper preset's hybrid and forest at one fleet size, warmed up, with its inputs."""

    def __init__(self, n: int, warmup: int, tmp: str) -> None:
        self.n = n
        self.cfg = load_config("paper", overrides={"out": f"{tmp}/run", **fleet_overrides(n)})
        t0 = time.process_time()
        self.env = make_env(self.cfg)
        self.algo = make_algorithm(self.cfg, env_spec(self.env))
        self.startup_ms = (time.process_time() - t0) * 1e3
        self.obs = warm_up(self.env, self.algo, warmup)
        self.inp = self.algo.planner.prepare(self.obs)
        self.x = np.concatenate([self.obs, plan_features(self.algo.policy.z)], axis=1).astype(
            np.float32
        )
        self.rewards = -plan_costs(self.obs)[0]
        # The learner of the replay-ratio row: the same network and replay, 3.2 N rows.
        batch = TrainConfig(replay_ratio=PAPER_RATIO).batch_for(n)
        dqn = self.algo.dqn
        self.kept = SpikingDQN(replace(dqn.config, batch_size=batch), dynamics=self.algo.dynamics)
        self.kept.buffer, self.kept.demos = dqn.buffer, dqn.demos
        self.twin = neuromorphic.load_backend("loihi-twin").build(self.algo.policy.exec_spec(), n)
        self.torch = neuromorphic.load_backend("torch-lif").build(self.algo.policy.exec_spec(), n)

    def sensing(self) -> Any:
        """The forest's sensors on the current state (a part of the env step)."""
        u = self.env.unwrapped
        return u._sensors.observe(
            u._occ, u._fleet, u._cov, u._t, u.max_cycles, u._idx, u._all_alive
        )

    def scoring(self) -> Any:
        """Plan scoring as a step does it: the planner's inputs, then the prior."""
        inp = self.algo.planner.prepare(self.obs)
        return plan_prior(inp.costs, inp.feasible)

    def plans(self) -> Any:
        """All agents' circuits on aer-noisy, through the run's mitigation."""
        a = self.algo
        return a.planner.sample(self.inp, a.qbackend, a.config.quantum.shots, a.mitigation)

    def reinforce(self, chunk: int | None) -> Callable[[], Any]:
        """One REINFORCE step of one segment (parameters restored after it)."""
        planner = self.algo.planner

        def step() -> Any:
            params, prev, old = planner.params, planner.params_prev, planner.shift_chunk
            planner.shift_chunk = chunk
            try:
                return planner.step(self.obs, self.rewards, method="parameter-shift")
            finally:
                planner.params, planner.params_prev, planner.shift_chunk = params, prev, old

        return step

    def twin_decision(self, one_call: bool) -> Callable[[], Any]:
        """The loihi-twin decision, by chunks or (the old way) in one window call."""

        def decide() -> Any:
            rows = torch_lif.DECIDE_CHUNK_ROWS
            torch_lif.DECIDE_CHUNK_ROWS = max(rows, self.n) if one_call else rows
            try:
                return self.twin.decide(self.x)
            finally:
                torch_lif.DECIDE_CHUNK_ROWS = rows

        return decide

    def sync(self, tiled: bool) -> Callable[[], Any]:
        """The weight sync into nengo-cpu, in place or (the old way) from tiled temporaries."""
        runner, spec = self.algo.runner, self.algo.policy.exec_spec()
        return (
            (lambda: tiled_sync(runner, spec)) if tiled else (lambda: runner.update_weights(spec))
        )

    def close(self) -> None:
        """Close the runners, the hybrid and the forest."""
        for closeable in (self.twin, self.torch, self.algo, self.env):
            closeable.close()


def tiled_sync(runner: Any, spec: Any) -> None:
    """``NengoRunner.update_weights`` as it was before fleets: every block-diagonal matrix's
    entries written from one tiled temporary of the whole fleet's weights."""
    Runner.update_weights(runner, spec)
    tr = transforms(runner.spec)
    sig, model = runner.sim.signals, runner.sim.model
    for g in runner._groups:
        for name, conn in g.conns.items():
            held = sig[model.sig[conn]["weights"]]
            if scipy.sparse.issparse(held):
                _writable(held.data)[...] = block_data(tr[name], g.copies)
            else:
                _writable(held)[...] = np.tile(tr[name], (g.copies, 1)).reshape(held.shape)
        for ens, key in (
            (g.hidden, "bias_hidden"),
            (g.output, "bias_out"),
            (g.guard, "bias_guard"),
        ):
            if ens is not None:
                _writable(sig[model.sig[ens.neurons]["bias"]])[...] = np.tile(tr[key], g.copies)


def _parts(f: _Fleet) -> list[tuple[str, Callable[[], Any], float, bool]]:
    """``(part, call, calls per step, counted in the step)`` of a paper-preset step."""
    a, every = f.algo, f.cfg.quantum.replan_every
    return [
        ("env: step (sensing included)", _EnvSteps(f.env), 1.0, True),
        ("env: sensing (observe)", f.sensing, 1.0, False),
        ("planner: plan scoring + prior", f.scoring, 1.0, True),
        ("quantum: aer-noisy plans + mitigation", f.plans, 1.0 / every, True),
        (
            "planner: exact plan distribution (KL gauge)",
            lambda: a.planner.distribution(f.inp),
            1.0,
            True,
        ),
        ("neuro: nengo-cpu decision", lambda: a.runner.decide(f.x), 1.0, True),
        ("neuro: loihi-twin decision", f.twin_decision(False), 1.0, False),
        ("neuro: torch-lif decision", lambda: f.torch.decide(f.x), 1.0, False),
        ("learner: spiking-DQN update (batch 32)", a.dqn.update, 1.0, True),
        (
            "learner: weight sync to nengo-cpu",
            lambda: a.runner.update_weights(a.policy.exec_spec()),
            1.0,
            True,
        ),
        (
            "planner: REINFORCE step (per segment)",
            f.reinforce(a.planner.shift_chunk),
            1.0 / every,
            True,
        ),
        # Last: its tensors of 3.2 N rows change what the allocator keeps for every later call.
        (
            f"learner: spiking-DQN update, replay_ratio {PAPER_RATIO:g} (batch 3.2 N)",
            f.kept.update,
            1.0,
            False,
        ),
    ]


def _usage() -> tuple[float, float, int]:
    """This process's user and system CPU seconds and minor page faults so far."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime, r.ru_stime, r.ru_minflt


def paired(fns: dict[str, Callable[[], Any]], repeats: int) -> dict[str, dict[str, float]]:
    """Median CPU ms (user + system), system ms and minor page faults of one call of each of
    ``fns``, called in turn in every round after one warm-up call of each."""
    for fn in fns.values():
        fn()
    got: dict[str, list[tuple[float, float, int]]] = {k: [] for k in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            u0, s0, f0 = _usage()
            fn()
            u1, s1, f1 = _usage()
            got[name].append((1e3 * (u1 - u0 + s1 - s0), 1e3 * (s1 - s0), f1 - f0))
    return {
        name: {
            "cpu": statistics.median(v[0] for v in rows),
            "sys": statistics.median(v[1] for v in rows),
            "minor_faults": statistics.median(v[2] for v in rows),
        }
        for name, rows in got.items()
    }


def measure_fleet(n: int, repeats: int, warmup: int) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The parts' rows at ``n`` agents, and the old-way comparisons (alternating rounds)."""
    with tempfile.TemporaryDirectory(prefix="qnm-fleet-") as tmp:
        f = _Fleet(n, warmup, tmp)
        try:
            old = {
                "loihi_twin": paired(
                    {"new": f.twin_decision(False), "old": f.twin_decision(True)}, repeats
                ),
                "reinforce": paired(
                    {
                        "new": f.reinforce(f.algo.planner.shift_chunk),
                        "old": f.reinforce(None),
                    },
                    repeats,
                ),
                "sync": paired({"new": f.sync(False), "old": f.sync(True)}, repeats),
            }
            rows = [
                {
                    "part": "start-up (env + hybrid + backends)",
                    "n": n,
                    "ms_per_call": f.startup_ms,
                    "calls_per_step": 0.0,
                    "in_step": False,
                },
            ]
            for name, fn, per_step, in_step in _parts(f):
                ms = 1e3 * median_time(fn, repeats, warmup=1, clock=time.process_time)
                rows.append(
                    {
                        "part": name,
                        "n": n,
                        "ms_per_call": ms,
                        "calls_per_step": per_step,
                        "in_step": in_step,
                    }
                )
        finally:
            f.close()
    for r in rows:
        r["ms_per_step"] = r["ms_per_call"] * r["calls_per_step"]
        r["ms_per_agent"] = (r["ms_per_step"] or r["ms_per_call"]) / n
    step = sum(r["ms_per_step"] for r in rows if r["in_step"])
    rows.append(
        {
            "part": "**paper step (the parts counted in it)**",
            "n": n,
            "ms_per_call": step,
            "calls_per_step": 1.0,
            "in_step": False,
            "ms_per_step": step,
            "ms_per_agent": step / n,
        }
    )
    return rows, old


def with_ratios(rows: list[dict[str, Any]], base: int = 100) -> list[dict[str, Any]]:
    """Each row with ``ratio_vs_base``: its ms per agent over the same part's at ``base``."""
    ref = {r["part"]: r["ms_per_agent"] for r in rows if r["n"] == base}
    for r in rows:
        got = ref.get(r["part"])
        r["ratio_vs_100"] = r["ms_per_agent"] / got if got else None
    return rows


def table(rows: list[dict[str, Any]], sizes: list[int]) -> str:
    """The markdown table: CPU ms per step and per agent at each size, ratios to N = 100."""
    head = "| part | calls per step | " + " | ".join(
        f"N = {n:,}: ms/step | ms/agent" for n in sizes
    )
    ratios = [n for n in sizes if n != 100]
    head += " | " + " | ".join(f"per agent {n:,} / 100" for n in ratios) + " |"
    lines = [head, "|---|---|" + "---|---|" * len(sizes) + "---|" * len(ratios)]
    by = {(r["part"], r["n"]): r for r in rows}
    for part in dict.fromkeys(r["part"] for r in rows):
        first = next(by[(part, n)] for n in sizes if (part, n) in by)
        calls = f"{first['calls_per_step']:.3g}" if first["calls_per_step"] else "once"
        cells = []
        for n in sizes:
            r = by.get((part, n))
            cells.append(
                "- | -"
                if r is None
                else f"{_ms(r['ms_per_step'] or r['ms_per_call'])} | {_ms(r['ms_per_agent'])}"
            )
        for n in ratios:
            r = by.get((part, n))
            cells.append(
                "" if r is None or r["ratio_vs_100"] is None else f"{r['ratio_vs_100']:.2f}"
            )
        lines.append(f"| {part} | {calls} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _ms(v: float) -> str:
    """Milliseconds to three significant digits (thousands with a separator)."""
    return f"{v:,.0f}" if v >= 1000 else f"{v:.3g}"


def old_way_table(old: dict[int, dict[str, Any]]) -> str:
    """Each change against the old way at each size: CPU ms (system ms in it), page faults."""
    lines = [
        "| part | N | now: CPU ms (system) | the old way: CPU ms (system) "
        "| old / now | minor page faults per call: now, old way |",
        "|---|---|---|---|---|---|",
    ]
    names = {
        "reinforce": "REINFORCE step, per segment (old way: one engine call)",
        "loihi_twin": "loihi-twin decision (old way: one window call)",
        "sync": "weight sync to nengo-cpu (old way: tiled temporaries)",
    }
    for key, name in names.items():
        for n, got in old.items():
            new, one = got[key]["new"], got[key]["old"]
            lines.append(
                f"| {name} | {n:,} | {new['cpu']:.1f} ({new['sys']:.1f}) | "
                f"{one['cpu']:.1f} ({one['sys']:.1f}) | {one['cpu'] / new['cpu']:.2f} | "
                f"{new['minor_faults']:,.0f}, {one['minor_faults']:,.0f} |"
            )
    return "\n".join(lines) + "\n"


def update_doc(text: str) -> None:
    """Replace the table of docs/fleets.md between its fleet markers (if it has them)."""
    doc = DOC.read_text(encoding="utf-8") if DOC.exists() else ""
    if BEGIN not in doc or END not in doc:
        return
    new = re.sub(
        re.escape(BEGIN) + ".*?" + re.escape(END), f"{BEGIN}\n{text}{END}", doc, flags=re.S
    )
    write_bytes_atomic(DOC, new.encode("utf-8"))


def summary_rows(
    rows: list[dict[str, Any]], old: dict[int, dict[str, Any]]
) -> list[dict[str, Any]]:
    """The rows ``python -m bench`` summarises (case, ours, peer, ratio, unit, goal)."""
    out = []
    big = max(old)
    step = next((r for r in rows if r["n"] == big and r["part"].startswith("**paper step")), None)
    if step is not None and step["ratio_vs_100"] is not None:
        out.append(
            {
                "case": f"paper step CPU per agent, {big:,} / 100 agents",
                "ours": step["ratio_vs_100"],
                "peer": "",
                "ratio": "",
                "unit": "x",
                "goal": "<= 1.2",
            }
        )
    cases = (
        ("reinforce", "REINFORCE step"),
        ("loihi_twin", "loihi-twin decision"),
        ("sync", "nengo-cpu weight sync"),
    )
    for key, name in cases:
        new, one = old[big][key]["new"]["cpu"], old[big][key]["old"]["cpu"]
        out.append(
            {
                "case": f"{name}, {big:,} agents: now vs the old way",
                "ours": new,
                "peer": one,
                "ratio": one / new,
                "unit": "CPU ms",
                "goal": "",
            }
        )
    return out


def measure_one(n: int, repeats: int, warmup: int, out: str) -> None:
    """One fleet size, in this process: its rows, old-way pairs and peak memory to ``out``."""
    rows, old = measure_fleet(n, repeats, warmup)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    write_json_atomic(Path(out), {"rows": rows, "old": old, "peak_rss_mib": peak})


def in_subprocess(n: int, repeats: int, warmup: int) -> dict[str, Any]:
    """:func:`measure_one` in a fresh Python process (a run is one process per fleet)."""
    with tempfile.TemporaryDirectory(prefix="qnm-fleet-") as tmp:
        out = Path(tmp) / "fleet.json"
        cmd = [sys.executable, "-m", "bench.fleet_bench", "--one", str(n), "--out", str(out)]
        cmd += ["--repeats", str(repeats), "--warmup", str(warmup)]
        subprocess.run(cmd, check=True, cwd=Path(__file__).resolve().parents[1])
        return json.loads(out.read_text())


def main(argv: list[str] | None = None) -> None:
    """Measure every size, print the tables, save ``bench/results/fleet.json`` and the doc's."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", default="10,100,1000", help="fleet sizes, comma-separated")
    ap.add_argument("--repeats", type=int, default=5, help="timed calls per part")
    ap.add_argument("--warmup", type=int, default=6, help="exploring steps before timing")
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)  # one size, in this process
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args([] if argv is None else argv)
    if args.one is not None:
        return measure_one(args.one, args.repeats, args.warmup, args.out)
    sizes = [int(v) for v in args.agents.split(",")]
    rows: list[dict[str, Any]] = []
    old: dict[int, dict[str, Any]] = {}
    peak: dict[int, float] = {}
    t0 = time.perf_counter()
    for n in sizes:
        got = in_subprocess(n, args.repeats, args.warmup)
        rows.extend(got["rows"])
        old[n], peak[n] = got["old"], got["peak_rss_mib"]
        print(f"N = {n}: done ({time.perf_counter() - t0:.0f} s)", flush=True)
    rows = with_ratios(rows)
    command = (
        f"python -m bench.fleet_bench --agents {args.agents} --repeats {args.repeats} "
        f"--warmup {args.warmup}"
    )
    at = measured()
    text = table(rows, sizes) + "\n" + old_way_table(old) + "\n"
    text += "Peak memory of the process (max RSS): " + ", ".join(
        f"{peak[n]:,.0f} MiB at {n:,} agents" for n in sizes
    )
    text += (
        f".\n\nMedian process CPU time of one call (user + system, all threads), "
        f"{args.repeats} calls after one, each fleet size in a process of its own, at "
        f"{at['commit']} on {at['date']}, load {at['load_1min']:g} (2 shared cores); "
        f"`{command}`, {time.perf_counter() - t0:.0f} s.\n"
    )
    print(text)
    write_json_atomic(
        RESULTS / "fleet.json",
        {
            "name": "fleet",
            "measured": at,
            "machine": machine(),
            "command": command,
            "statistic": "median process CPU ms of one call; old way: alternating rounds",
            "parts": rows,
            "old_way": {str(n): v for n, v in old.items()},
            "peak_rss_mib": {str(n): v for n, v in peak.items()},
            "rows": summary_rows(rows, old),
            "wall_s": time.perf_counter() - t0,
        },
    )
    update_doc(text)
    return None


if __name__ == "__main__":
    main(sys.argv[1:])
