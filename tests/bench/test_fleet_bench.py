"""bench.fleet_bench: the forest per agent, its pairing, its ratios and tables, its old sync."""

import numpy as np
import scipy.sparse

from bench import fleet_bench as fb
from qnm_hw.hardware.neuromorphic import NetworkSpec, load_backend
from qnm_hw.spiking.guard import guard_for


def test_the_paper_forest_per_agent():
    assert fb.fleet_overrides(10)["env"] == {
        "n_agents": 10, "size": [40, 40, 10], "options": {"n_dynamic_obstacles": 8}
    }  # fmt: skip
    assert fb.fleet_overrides(100)["env"]["size"] == [126, 126, 10]
    env = fb.fleet_overrides(1000)["env"]
    assert env["size"] == [400, 400, 10] and env["options"]["n_dynamic_obstacles"] == 800


def test_paired_calls_each_in_turn_and_reports_cpu_system_and_faults():
    calls = []
    out = fb.paired({"new": lambda: calls.append("n"), "old": lambda: calls.append("o")}, 2)
    assert calls == ["n", "o"] * 3  # one warm-up call each, then alternating rounds
    assert all(set(v) == {"cpu", "sys", "minor_faults"} and v["cpu"] >= 0 for v in out.values())


def _row(part, n, ms):
    return {"part": part, "n": n, "ms_per_call": ms, "calls_per_step": 1.0, "ms_per_step": ms,
            "ms_per_agent": ms / n, "in_step": True}  # fmt: skip


def test_ratios_are_per_agent_against_100_agents_and_the_table_has_every_size():
    rows = fb.with_ratios([_row("env", 10, 1.0), _row("env", 100, 2.0), _row("env", 1000, 30.0)])
    assert [r["ratio_vs_100"] for r in rows] == [5.0, 1.0, 1.5]
    text = fb.table(rows, [10, 100, 1000])
    lines = text.splitlines()
    assert lines[0].count("|") == lines[1].count("|") == lines[2].count("|") == 11
    assert lines[2] == "| env | 1 | 1 | 0.1 | 2 | 0.02 | 30 | 0.03 | 5.00 | 1.50 |"


def _synced(runner):
    """Copies of the signals a weight sync writes: every connection's weights, every bias."""
    sig, model = runner.sim.signals, runner.sim.model
    out = []
    for g in runner._groups:
        held = [sig[model.sig[conn]["weights"]] for conn in g.conns.values()]
        ensembles = [e for e in (g.hidden, g.output, g.guard) if e is not None]
        held += [sig[model.sig[e.neurons]["bias"]] for e in ensembles]
        out += [np.array(h.data if scipy.sparse.issparse(h) else h, copy=True) for h in held]
    return out


def _same(xs, ys):
    return all(np.array_equal(a, b) for a, b in zip(xs, ys, strict=True))


def test_the_old_sync_writes_the_signals_the_new_one_writes():
    # The benchmark's old way is the sync as it was: the same weights in nengo-cpu's signals.
    spec = NetworkSpec.random(41, 16, 9, seed=2, guard=guard_for(41, 9))
    runner = load_backend("nengo-cpu").build(spec, 3)
    try:
        built = runner.spec
        sig, model = runner.sim.signals, runner.sim.model
        conns = [c for g in runner._groups for c in g.conns.values()]
        assert all(scipy.sparse.issparse(sig[model.sig[c]["weights"]]) for c in conns)
        new = built.replace(w_hidden=built.w_hidden * 1.5, b_out=built.b_out + 0.2)
        new = new.with_guard(built.guard)
        before = _synced(runner)
        fb.tiled_sync(runner, new)
        old = _synced(runner)
        assert not _same(before, old)
        fb.tiled_sync(runner, built)  # back to the built weights, the old way
        assert _same(before, _synced(runner))
        runner.update_weights(new)  # and the new way writes what the old one wrote
        assert _same(old, _synced(runner))
        x = np.random.default_rng(2).uniform(-1, 1, (3, 41)).astype(np.float32)
        torch = load_backend("torch-lif").build(new, 3)
        np.testing.assert_array_equal(runner.decide(x).spike_counts, torch.decide(x).spike_counts)
    finally:
        runner.close()
