"""Robust Return, Policy Deviation and the drops against nominal, with paired bootstrap CIs.

Per condition, over the evaluation episodes (the same episode seeds as the nominal
evaluation, so episode k of a condition and episode k of nominal are a matched pair) and,
where several runs are pooled, their seeds:

* **Robust Return**: the mean return, coverage and violation rate under the perturbation;
* **Policy Deviation**: the mean over agent-steps of the total-variation distance between the
  nominal and the perturbed decision on the same states (the disagreement rate for a
  deterministic policy; :mod:`~qnm_hw.evaluation.robustness.perceive`);
* **drops**: nominal minus perturbed return and coverage, perturbed minus nominal violation
  rate (positive: worse), each the mean of the per-episode paired differences.

Every interval is a 95% percentile bootstrap of the mean that resamples episodes within each
seed (:func:`~qnm_hw.evaluation.compare.statistics.stratified_bootstrap_ci`, the seeds as
strata), and a drop resamples the *pairs*, so the interval is the paired one.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: The measured columns of every episode: (key, label, higher is better).
MEASURES = (
    ("return", "return", True),
    ("coverage", "coverage", True),
    ("violation_rate", "violation rate", False),
    ("policy_deviation", "Policy Deviation", False),
)
#: The paired drops: (key, measure, sign): ``sign * (perturbed - nominal)``, positive = worse.
DROPS = (
    ("return_drop", "return", -1.0),
    ("coverage_drop", "coverage", -1.0),
    ("violation_rate_increase", "violation_rate", 1.0),
)


def interval(values: np.ndarray, *, reps: int = 2000, seed: int = 0) -> dict[str, Any]:
    """Mean and 95% CI of ``values`` ``[episodes]`` or ``[episodes, seeds]`` (None if empty)."""
    # Imported here: compare reports this package's numbers (its tasks run it), so a
    # module-level import of compare from here would make the two packages import each other.
    from qnm_hw.evaluation.compare.statistics import stratified_bootstrap_ci

    v = np.asarray(values, dtype=np.float64)
    if v.size == 0 or not np.isfinite(v).all():
        return {"mean": None, "ci": [None, None], "n": int(v.size)}
    low, high = stratified_bootstrap_ci(v, np.mean, reps=reps, seed=seed)
    return {"mean": float(v.mean()), "ci": [low, high], "n": int(v.size)}


def column(rows: list[list[dict[str, float]]], key: str) -> np.ndarray:
    """``[episodes, seeds]`` of ``key`` from per-seed lists of episode rows."""
    return np.array([[r[key] for r in seed_rows] for seed_rows in rows], dtype=np.float64).T


def summarise(
    rows: list[list[dict[str, float]]],
    nominal: list[list[dict[str, float]]],
    *,
    reps: int = 2000,
    seed: int = 0,
) -> dict[str, Any]:
    """Every measure and drop of one condition against nominal (rows per seed, paired by index).

    Args:
        rows: Per seed, the condition's episode rows.
        nominal: Per seed, the nominal episode rows (the same episode seeds, same order).
        reps: Bootstrap resamples.
        seed: Bootstrap seed (intervals are reproducible).
    """
    out = {key: interval(column(rows, key), reps=reps, seed=seed) for key, _, _ in MEASURES}
    for key, measure, sign in DROPS:
        diff = sign * (column(rows, measure) - column(nominal, measure))
        out[key] = interval(diff, reps=reps, seed=seed)
    return out
