"""bench.levers_bench: its paired timing, its equality check, its Aer option scope, its rows."""

import numpy as np
import pytest

from bench import levers_bench as lb
from bench.common import interleaved_ms
from qnm_hw.hardware.quantum import load_backend


def test_paired_calls_both_sides_in_turn_and_keeps_each_sides_median():
    calls = []
    out = lb.paired(lambda: calls.append("o"), lambda: calls.append("p"), repeats=3)
    assert calls == ["o", "p"] * 4  # one warm-up call each, then alternating rounds
    assert set(out) == {"ours_wall", "ours_cpu", "peer_wall", "peer_cpu"}
    assert all(v >= 0.0 for v in out.values())


def test_interleaved_without_warm_up_calls_each_in_turn_per_round():
    calls = []
    out = interleaved_ms({"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, 2, 0)
    assert calls == ["a", "b", "a", "b"]
    assert set(out) == {"a", "b"} and all(set(t) == {"wall", "cpu"} for t in out.values())


def test_compared_is_bit_for_bit():
    a = np.array([0.1, 0.2, 0.3])
    assert lb.compared(a, a.copy()) == {"same_values": True, "max_abs_diff": 0.0}
    b = a + np.array([0.0, 1e-17, 2e-16])
    got = lb.compared(a, b)
    assert got["same_values"] is False and 0.0 < got["max_abs_diff"] < 1e-15


def test_aer_options_hold_only_inside_the_block_even_on_error():
    sim = load_backend("aer-noisy").simulator
    before = sim.options.max_parallel_experiments
    with pytest.raises(RuntimeError), lb.aer_options(sim, max_parallel_experiments=3):
        assert sim.options.max_parallel_experiments == 3
        raise RuntimeError("boom")
    assert sim.options.max_parallel_experiments == before


def test_rows_give_each_lever_a_wall_and_a_cpu_ratio_of_peer_over_ours():
    lever = {
        "lever": "x",
        "peer_name": "y",
        "ours_wall": 2.0,
        "peer_wall": 5.0,
        "ours_cpu": 4.0,
        "peer_cpu": 2.0,
    }
    got = [(r["case"], r["ratio"], r["unit"]) for r in lb.rows([lever])]
    assert got == [("x (wall)", 2.5, "ms"), ("x (cpu)", 0.5, "CPU ms")]


class _Learner:
    def __init__(self, losses):
        self.losses = iter(losses)

    def update(self):
        return {"loss": next(self.losses)}


def test_lockstep_names_the_first_update_whose_losses_differ():
    assert lb.lockstep(_Learner([1.0, 2.0, 3.0]), _Learner([1.0, 2.0, 3.5]), 3) == 2
    assert lb.lockstep(_Learner([1.0, 2.0]), _Learner([1.0, 2.0]), 2) is None


@pytest.mark.parametrize("flag", ["--repeats", "--warmup"])
def test_a_count_below_one_is_a_usage_error_before_anything_runs(flag, capsys):
    with pytest.raises(SystemExit) as exc:
        lb.main([flag, "0"])
    assert exc.value.code == 2
    assert "must be at least 1" in capsys.readouterr().err
