"""bench.port_count_margin: the paired statistics, and (slow) the margin-trained policy on Loihi."""

import pytest

from bench import port_count_margin as bench


def _row(**values):
    return {k: values.get(k, 0.0) for k in bench.METRICS}


def test_paired_differences_are_on_minus_off_by_seed():
    off = [_row(**{"return": r}) for r in (50.0, 60.0, 70.0)]
    on = [_row(**{"return": r}) for r in (51.0, 62.0, 73.0)]
    got = bench.paired(off, on)["return"]
    assert got["delta_mean"] == pytest.approx(2.0)
    lo, hi = got["ci95"]  # t-interval of (1, 2, 3): 2 +- 4.303 * 1 / sqrt(3)
    assert (lo, hi) == pytest.approx((2 - 2.4842, 2 + 2.4842), abs=1e-3)
    assert got["wilcoxon_p"] == pytest.approx(0.25)  # exact, 3 positive pairs
    assert bench.paired(off, off)["return"]["wilcoxon_p"] == 1.0


@pytest.mark.slow
def test_a_nengo_policy_trained_with_a_count_margin_keeps_its_decisions_on_loihi(tmp_path):
    """Demo preset, seed 0 (about 3 minutes): measured 0.967 / 0.967 untuned (off: 0.894)."""
    bundle = bench._train(tmp_path, "on", 0, {"count_margin": 4.0, "count_margin_weight": 0.3})
    got = bench.measure(bundle, 6)
    assert max(got["agreement_2ms"], got["agreement_1ms"]) >= 0.95, got


def test_each_margin_has_its_own_result_files():
    assert bench.result_path(4.0, 0.3) == bench.OUT
    six = bench.result_path(6.0, 0.3)
    assert six.name == "nengo_count_margin_training_m6_w0p3"
    assert six.with_suffix(".md").name == "nengo_count_margin_training_m6_w0p3.md"
    assert bench.result_path(8.0, 1.0).name == "nengo_count_margin_training_m8_w1"
