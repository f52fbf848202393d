"""Statistics of a comparison: IQM, stratified bootstrap CIs, paired Wilcoxon tests.

Following Agarwal et al. 2021 ("Deep RL at the edge of the statistical precipice", rliable):
report the interquartile mean (IQM, the mean of the middle 50% of runs: robust to outlier
runs, more efficient than the median) and the mean, each with a 95% percentile confidence
interval from a *stratified* bootstrap: runs are resampled with replacement within each task
(stratum), so every resample keeps every task. This environment is one task, so the strata
are trivial today; the function takes ``[runs, tasks]`` so more tasks drop in.

Paired tests: runs of two algorithms with the same seed share every environment seed
(:func:`qnm_hw.runs.driver.episode_seed`), so they are matched pairs; the Wilcoxon signed-rank test
(``scipy.stats.wilcoxon``) compares them, with the matched-pairs rank-biserial correlation
(Kerby 2014) as effect size: ``r = (T+ - T-) / (T+ + T-)`` over the ranks of the non-zero
differences, in [-1, 1], +1 when every pair favours the first algorithm. p-values are also
given Holm-adjusted over the baselines of a metric (family-wise error).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
from scipy import stats

from qnm_hw.core.errors import ValidationError


def iqm(x: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """Interquartile mean: the mean of the middle 50% (25% trimmed from each end)."""
    return stats.trim_mean(np.asarray(x, dtype=np.float64), 0.25, axis=axis)


def _as_matrix(scores: np.ndarray) -> np.ndarray:
    s = np.asarray(scores, dtype=np.float64)
    if s.ndim == 1:
        s = s[:, None]
    if s.ndim != 2 or s.shape[0] < 1:
        raise ValidationError(f"scores must be [runs] or [runs, tasks], got shape {s.shape}")
    return s


def stratified_bootstrap_ci(
    scores: np.ndarray,
    statistic: Callable[..., np.ndarray | float],
    *,
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile CI of ``statistic`` over runs, resampling runs within each task.

    Args:
        scores: ``[runs]`` or ``[runs, tasks]``.
        statistic: A reduction taking ``axis`` (``np.mean``, :func:`iqm`): applied to all
            resamples at once, ``axis=1`` of ``[reps, runs * tasks]`` (each row a resample's
            scores, flattened), the same numbers as one call per resample.
        reps: Bootstrap resamples.
        confidence: Coverage of the interval.
        seed: Seed of the resampling (the CIs are reproducible).

    Returns:
        ``(low, high)``; both equal the statistic when there is a single run.
    """
    s = _as_matrix(scores)
    runs, tasks = s.shape
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, runs, size=(reps, runs, tasks))  # independent per task: stratified
    resampled = s[idx, np.arange(tasks)[None, None, :]]  # [reps, runs, tasks]
    values = np.asarray(statistic(resampled.reshape(reps, -1), axis=1))
    alpha = (1.0 - confidence) / 2.0
    return float(np.quantile(values, alpha)), float(np.quantile(values, 1.0 - alpha))


@dataclass(frozen=True)
class Summary:
    """Aggregate of one algorithm on one metric over runs."""

    n: int
    mean: float
    mean_ci: tuple[float, float]
    iqm: float
    iqm_ci: tuple[float, float]
    std: float

    def to_dict(self) -> dict[str, object]:
        """JSON-able form."""
        return asdict(self)


def summarize(values: np.ndarray, *, reps: int = 2000, seed: int = 0) -> Summary | None:
    """Mean and IQM with 95% stratified bootstrap CIs; None when no value is finite."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return None
    return Summary(
        n=len(v),
        mean=float(v.mean()),
        mean_ci=stratified_bootstrap_ci(v, np.mean, reps=reps, seed=seed),
        iqm=float(iqm(v)),
        iqm_ci=stratified_bootstrap_ci(v, iqm, reps=reps, seed=seed),
        std=float(v.std(ddof=1)) if len(v) > 1 else 0.0,
    )


@dataclass(frozen=True)
class PairedTest:
    """Wilcoxon signed-rank test of ``x`` against ``y`` (matched by seed)."""

    n: int
    n_nonzero: int
    statistic: float
    p_value: float
    rank_biserial: float
    median_difference: float

    def to_dict(self) -> dict[str, object]:
        """JSON-able form."""
        return asdict(self)


def rank_biserial(x: np.ndarray, y: np.ndarray) -> float:
    """Matched-pairs rank-biserial correlation of ``x - y`` (zeros dropped, ties averaged)."""
    d = np.asarray(x, np.float64) - np.asarray(y, np.float64)
    d = d[d != 0]
    if len(d) == 0:
        return 0.0
    ranks = stats.rankdata(np.abs(d))
    plus, minus = ranks[d > 0].sum(), ranks[d < 0].sum()
    return float((plus - minus) / (plus + minus))


def wilcoxon_paired(x: np.ndarray, y: np.ndarray) -> PairedTest:
    """Two-sided Wilcoxon signed-rank test of paired samples, with its effect size.

    Zero differences are dropped (Wilcoxon's original treatment); with none left the test
    cannot reject and ``p = 1``. scipy picks the exact null distribution for small samples
    without ties, the normal approximation otherwise.
    """
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if x.shape != y.shape or x.ndim != 1:
        raise ValidationError(
            f"paired samples must be 1-d of equal length, got {x.shape}, {y.shape}"
        )
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    d = x - y
    nz = int((d != 0).sum())
    med = float(np.median(d)) if len(d) else math.nan
    if nz == 0:
        return PairedTest(len(d), 0, 0.0, 1.0, 0.0, med)
    res = stats.wilcoxon(x, y, zero_method="wilcox", alternative="two-sided")
    return PairedTest(len(d), nz, float(res.statistic), float(res.pvalue), rank_biserial(x, y), med)


def holm(p_values: list[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values (same order as given)."""
    p = np.asarray(p_values, np.float64)
    m = len(p)
    order = np.argsort(p)
    adjusted = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        adjusted[i] = running
    return adjusted.tolist()
