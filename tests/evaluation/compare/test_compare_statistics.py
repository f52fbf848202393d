"""Known answers of the comparison statistics."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from qnm_hw.evaluation.compare.statistics import (
    holm,
    iqm,
    rank_biserial,
    stratified_bootstrap_ci,
    summarize,
    wilcoxon_paired,
)


def test_iqm_is_the_mean_of_the_middle_half():
    assert iqm(np.arange(1, 9)) == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    assert iqm([0, 0, 1, 1, 1, 1, 100, -100]) == pytest.approx(0.75)  # outliers trimmed


def test_bootstrap_ci_is_seeded_and_brackets_the_statistic():
    x = np.random.default_rng(0).normal(5.0, 1.0, 10)
    a = stratified_bootstrap_ci(x, np.mean, seed=3)
    assert a == stratified_bootstrap_ci(x, np.mean, seed=3)
    assert a != stratified_bootstrap_ci(x, np.mean, seed=4)
    assert a[0] < x.mean() < a[1]
    assert stratified_bootstrap_ci([2.0], np.mean) == (2.0, 2.0)  # one run: no spread


@pytest.mark.parametrize("statistic", [np.mean, iqm])
def test_bootstrap_ci_is_the_per_resample_loops_to_the_bit(statistic):
    """All resamples reduced in one call: the numbers one call per resample gives."""
    x = np.random.default_rng(1).normal(40.0, 25.0, (12, 2))
    rng = np.random.default_rng(7)
    idx = rng.integers(0, 12, size=(500, 12, 2))
    loop = np.array([statistic(r.reshape(-1)) for r in x[idx, np.arange(2)[None, None, :]]])
    want = (float(np.quantile(loop, 0.025)), float(np.quantile(loop, 0.975)))
    assert stratified_bootstrap_ci(x, statistic, reps=500, seed=7) == want


def test_bootstrap_is_stratified_per_task():
    # task 0 scores are all 0, task 1 all 10: every stratified resample keeps both tasks,
    # so the mean over all scores is exactly 5 in every resample.
    scores = np.array([[0.0, 10.0]] * 6)
    assert stratified_bootstrap_ci(scores, np.mean, reps=200) == (5.0, 5.0)


def test_summary_ignores_missing_values():
    s = summarize(np.array([1.0, np.nan, 3.0]))
    assert s.n == 2 and s.mean == 2.0
    assert summarize(np.array([np.nan, np.nan])) is None


def test_rank_biserial_known_answer():
    # differences 1, 2, 3, -4 -> ranks 1, 2, 3, 4: T+ = 6, T- = 4 -> r = 0.2
    assert rank_biserial(np.array([1.0, 2, 3, -4]), np.zeros(4)) == pytest.approx(0.2)
    assert rank_biserial(np.ones(5), np.zeros(5)) == 1.0
    assert rank_biserial(np.zeros(5), np.ones(5)) == -1.0


def test_wilcoxon_matches_scipy_and_handles_ties_and_zeros():
    rng = np.random.default_rng(1)
    x, y = rng.normal(1, 1, 10), rng.normal(0, 1, 10)
    t = wilcoxon_paired(x, y)
    ref = stats.wilcoxon(x, y)
    assert t.p_value == pytest.approx(ref.pvalue) and t.statistic == pytest.approx(ref.statistic)
    # all ten pairs favour x: exact two-sided p = 2 / 2^10
    assert wilcoxon_paired(np.arange(10) + 1.0, np.zeros(10)).p_value == pytest.approx(2 / 1024)
    same = wilcoxon_paired(np.ones(6), np.ones(6))
    assert same.p_value == 1.0 and same.rank_biserial == 0.0 and same.n_nonzero == 0


def test_holm_known_answer():
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.5]) == [0.5]
