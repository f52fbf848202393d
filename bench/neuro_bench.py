"""One decision (20 ms at dt 1 ms) for 10 agents on every neuromorphic path, in one run.

Cases: Nengo one network (ours) vs 10 separate Nengo simulators (naive); that network with its
agents stacked, one ensemble per population (ours, nengo-cpu's layout) vs one ensemble per agent
and population (the earlier layout), with the same spike counts checked; the Loihi emulator with
inputs as compartment biases (ours) vs nengo-loihi's standard Node input (naive); torch-lif
batched vs the batched numpy LIF (the practical limit); the Loihi emulator's bit-exact torch twin
(``loihi-twin``) vs torch-lif (goal: within 2x) and vs the emulator it reproduces. Also:
weight-sync cost (in place vs rebuild) and build times (the energy model: ``bench.energy_bench``).

Run: ``.venv/bin/python -m bench.neuro_bench``
"""

from __future__ import annotations

import time
import warnings
from collections import Counter

import numpy as np
import torch

from bench.common import median_time, save_result
from qnm_hw.core.registry import load_profile
from qnm_hw.hardware.neuromorphic import NetworkSpec, load_backend
from qnm_hw.hardware.neuromorphic.loihi import LoihiBackend, LoihiOptions
from qnm_hw.hardware.neuromorphic.nengo_cpu import NengoRunner
from qnm_hw.hardware.neuromorphic.numpy_lif import numpy_window
from qnm_hw.spiking.guard import guard_for

N_AGENTS = 10


def _timed_build(make):
    t0 = time.perf_counter()
    out = make()
    return out, time.perf_counter() - t0


def main() -> None:
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")  # nengo-loihi build diagnostics; not part of the timing
    spec = NetworkSpec.random(41, 128, 9, seed=0, guard=guard_for(41, 9))
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (N_AGENTS, 41)).astype(np.float32)
    x[:, 9:27] = rng.uniform(0, 0.55, (N_AGENTS, 18))

    nengo_one, b_nengo = _timed_build(lambda: load_backend("nengo-cpu").build(spec, N_AGENTS))
    nengo_per_agent = NengoRunner(spec, N_AGENTS, "nengo-cpu", 0, stacked=False)
    nengo_sep, b_sep = _timed_build(
        lambda: [load_backend("nengo-cpu").build(spec, 1) for _ in range(N_AGENTS)]
    )
    emu, b_emu = _timed_build(lambda: load_backend("loihi-emu").build(spec, N_AGENTS))
    naive_backend = LoihiBackend(
        load_profile("loihi-emu"), LoihiOptions(input_mode="node", guard_fanout=1)
    )
    emu_naive, b_emu_naive = _timed_build(lambda: naive_backend.build(spec, N_AGENTS))
    tl, b_torch = _timed_build(lambda: load_backend("torch-lif").build(spec, N_AGENTS))
    twin, _ = _timed_build(lambda: load_backend("loihi-twin").build(spec, N_AGENTS))

    t = {
        "nengo_one": median_time(lambda: nengo_one.decide(x), repeats=15, warmup=2),
        "nengo_per_agent": median_time(lambda: nengo_per_agent.decide(x), repeats=15, warmup=2),
        "nengo_separate": median_time(
            lambda: [r.decide(x[i : i + 1]) for i, r in enumerate(nengo_sep)], repeats=15, warmup=2
        ),
        "emu_bias": median_time(lambda: emu.decide(x), repeats=9, warmup=1),
        "emu_node": median_time(lambda: emu_naive.decide(x), repeats=5, warmup=1),
        "torch": median_time(lambda: tl.decide(x), repeats=31, warmup=3),
        "numpy": median_time(lambda: numpy_window(spec, x), repeats=31, warmup=3),
        "twin": median_time(lambda: twin.decide(x), repeats=31, warmup=3),
    }
    same = np.array_equal(twin.decide(x).spike_counts, emu.decide(x).spike_counts)
    same_nengo = np.array_equal(
        nengo_one.decide(x).spike_counts, nengo_per_agent.decide(x).spike_counts
    )
    new = spec.replace(w_out=spec.w_out * 1.01).with_guard(spec.guard)
    sync = {
        "nengo_in_place": median_time(lambda: nengo_one.update_weights(new), repeats=9),
        "nengo_rebuild": median_time(
            lambda: load_backend("nengo-cpu").build(new, N_AGENTS).close(), repeats=3
        ),
        "emu_rebuild": median_time(lambda: emu.update_weights(new), repeats=3),
        "torch": median_time(lambda: tl.update_weights(new), repeats=9),
    }
    # Operators Nengo's simulator runs per step, by type: the cost the stacked layout removes.
    # The per-agent total changes between processes: the optimiser merges in set order.
    operators = {
        name: dict(Counter(type(op).__name__ for op in r.sim.step_order))
        for name, r in (("nengo_one", nengo_one), ("nengo_per_agent", nengo_per_agent))
    }
    n_ops = {name: sum(counts.values()) for name, counts in operators.items()}
    ms = lambda s: s * 1e3  # noqa: E731
    rows = [
        {
            "case": "nengo: one network vs 10 simulators",
            "ours": ms(t["nengo_one"]),
            "peer": ms(t["nengo_separate"]),
            "ratio": t["nengo_separate"] / t["nengo_one"],
            "unit": "ms",
        },
        {
            "case": (
                f"nengo: stacked vs per-agent populations (same spike counts: {same_nengo}; "
                f"{n_ops['nengo_one']} vs {n_ops['nengo_per_agent']} operators per step)"
            ),
            "ours": ms(t["nengo_one"]),
            "peer": ms(t["nengo_per_agent"]),
            "peer_name": "one ensemble per agent and population",
            "ratio": t["nengo_per_agent"] / t["nengo_one"],
            "unit": "ms",
        },
        {
            "case": "loihi-emu: bias inputs vs Node inputs",
            "ours": ms(t["emu_bias"]),
            "peer": ms(t["emu_node"]),
            "ratio": t["emu_node"] / t["emu_bias"],
            "unit": "ms",
        },
        {
            "case": "torch-lif vs numpy limit (goal: ratio >= 0.5, within 2x)",
            "ours": ms(t["torch"]),
            "peer": ms(t["numpy"]),
            "peer_name": "numpy batched LIF",
            "ratio": t["numpy"] / t["torch"],
            "unit": "ms",
        },
        {
            "case": "loihi twin (torch) vs torch-lif (goal: ratio >= 0.5, within 2x)",
            "ours": ms(t["twin"]),
            "peer": ms(t["torch"]),
            "peer_name": "torch-lif",
            "ratio": t["torch"] / t["twin"],
            "unit": "ms",
        },
        {
            "case": f"loihi twin vs loihi-emu (same spike counts: {same})",
            "ours": ms(t["twin"]),
            "peer": ms(t["emu_bias"]),
            "peer_name": "loihi-emu",
            "ratio": t["emu_bias"] / t["twin"],
            "unit": "ms",
        },
        {
            "case": "nengo weight sync: in place vs rebuild",
            "ours": ms(sync["nengo_in_place"]),
            "peer": ms(sync["nengo_rebuild"]),
            "ratio": sync["nengo_rebuild"] / sync["nengo_in_place"],
            "unit": "ms",
        },
    ]
    print(
        f"one decision, {N_AGENTS} agents, {spec.steps} steps x {spec.dt * 1e3:g} ms "
        f"(n_in 41, hidden 128, out 9, guard 18)"
    )
    print(f"{'case':42s} {'ours':>10s} {'peer':>10s} {'ratio':>8s}")
    for r in rows:
        print(
            f"{r['case']:42s} {r['ours']:9.2f}{r['unit']} {r['peer']:9.2f}{r['unit']} "
            f"{r['ratio']:7.2f}x"
        )
    print(
        f"weight sync: loihi-emu rebuild {ms(sync['emu_rebuild']):.1f} ms, "
        f"torch {ms(sync['torch']):.3f} ms"
    )
    print(
        f"builds (once): nengo {b_nengo:.2f}s, 10 nengo {b_sep:.2f}s, emu {b_emu:.2f}s, "
        f"emu naive {b_emu_naive:.2f}s, torch {b_torch * 1e3:.1f}ms"
    )
    for r in [nengo_one, nengo_per_agent, emu, emu_naive, tl, twin, *nengo_sep]:
        r.close()
    save_result(
        "neuro",
        rows,
        decide_ms={k: ms(v) for k, v in t.items()},
        sync_ms={k: ms(v) for k, v in sync.items()},
        operators=operators,
        build_s={
            "nengo_one": b_nengo,
            "nengo_separate": b_sep,
            "emu_bias": b_emu,
            "emu_node": b_emu_naive,
            "torch": b_torch,
        },
    )


if __name__ == "__main__":
    main()
