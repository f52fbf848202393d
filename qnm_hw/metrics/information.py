"""Information-theoretic explainability metrics (the paper's Section on explainability).

All functions take probability rows (last axis sums to 1) or integer samples and work in nats.
"""

from __future__ import annotations

import numpy as np
from scipy import special

from qnm_hw.env.layout import OBS_LAYOUT

_EPS = 1e-12


def entropy(p: np.ndarray) -> np.ndarray:
    """Shannon entropy of each row of ``p`` (nats)."""
    p = np.asarray(p, dtype=np.float64)
    return -np.sum(np.where(p > 0, p * np.log(np.maximum(p, _EPS)), 0.0), axis=-1)


def kl_divergence(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """KL(p || q) of each row (nats); q is floored so a zero in q gives a large finite value."""
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    ratio = np.log(np.maximum(p, _EPS)) - np.log(np.maximum(q, _EPS))
    return np.sum(np.where(p > 0, p * ratio, 0.0), axis=-1)


def uniform_fit_p(probs: np.ndarray, support: np.ndarray, shots: int) -> np.ndarray:
    """p-value per row that ``shots`` draws with frequencies ``probs`` came from a uniform.

    The G-test (log-likelihood ratio, Sokal & Rohlf; ``scipy.stats.power_divergence`` with
    ``lambda_="log-likelihood"`` row by row): ``G = 2 * shots * KL(probs || uniform on
    support)``, chi-squared with ``|support| - 1`` degrees of freedom. A row whose support
    holds one value is as far from flat as a row can be (p = 0).

    Args:
        probs: Observed frequencies ``[n, k]`` (rows sum to 1 over ``support``).
        support: bool ``[n, k]``: the values the uniform spreads over.
        shots: Draws behind each row.
    """
    support = np.asarray(support, dtype=bool)
    k = support.sum(axis=-1)
    uniform = support / np.maximum(k, 1)[..., None]
    g = 2.0 * shots * kl_divergence(np.where(support, probs, 0.0), uniform)
    # chi2.sf(g, df) is chdtrc(df, g), which scipy.stats calls, without importing scipy.stats
    # (0.4 s of the CLI's start-up and a port's); below 0 chi2.sf is 1 and chdtrc NaN:
    # round-off of a KL of 0 is clipped to the support.
    return np.where(k > 1, special.chdtrc(np.maximum(k - 1, 1), np.maximum(g, 0.0)), 0.0)


def js_divergence(dists: np.ndarray) -> float:
    """Generalised Jensen-Shannon divergence of n distributions (rows), equal weights (nats).

    JS = H(mean) - mean(H): 0 when all agents act alike, up to log(n) when disjoint. Used as
    the exploration-diversity metric between agents' action distributions.
    """
    dists = np.asarray(dists, dtype=np.float64)
    if dists.ndim != 2 or len(dists) < 2:
        return 0.0
    return float(entropy(dists.mean(axis=0)) - entropy(dists).mean())


def empirical_distribution(samples: np.ndarray, n_values: int) -> np.ndarray:
    """Histogram of integer samples as a distribution over ``n_values`` outcomes."""
    counts = np.bincount(np.asarray(samples, dtype=np.int64).ravel(), minlength=n_values)
    total = counts.sum()
    return counts / total if total else np.full(n_values, 1.0 / n_values)


def mutual_information(x: np.ndarray, y: np.ndarray) -> float:
    """Plug-in estimate of I(X; Y) (nats) from paired discrete samples, Miller-Madow corrected.

    The correction subtracts the first-order bias (|X||Y| - |X| - |Y| + 1) / (2N) of the
    plug-in estimator, and the estimate is clipped at 0.
    """
    x = np.asarray(x).ravel()
    y = np.asarray(y).ravel()
    if len(x) != len(y):
        raise ValueError("x and y must have the same number of samples")
    n = len(x)
    if n == 0:
        return 0.0
    _, xi = np.unique(x, return_inverse=True)
    _, yi = np.unique(y, return_inverse=True)
    kx, ky = xi.max() + 1, yi.max() + 1
    joint = np.bincount(xi * ky + yi, minlength=kx * ky).reshape(kx, ky) / n
    px, py = joint.sum(axis=1), joint.sum(axis=0)
    nz = joint > 0
    mi = float(np.sum(joint[nz] * (np.log(joint[nz]) - np.log(np.outer(px, py)[nz]))))
    bias = (nz.sum() - (px > 0).sum() - (py > 0).sum() + 1) / (2 * n)
    return max(0.0, mi - bias)


def conditional_mutual_information(
    x: np.ndarray, y: np.ndarray, given: np.ndarray, *, shuffles: int = 20, seed: int = 0
) -> float:
    """Shuffle-corrected plug-in estimate of I(X; Y | S) (nats) from paired discrete samples.

    The plug-in value H(X,S) + H(Y,S) - H(X,Y,S) - H(S) is biased upwards when a stratum of S
    holds few samples (it reads sampling noise as dependence). The correction subtracts its
    mean over ``shuffles`` copies in which X is permuted *within* each stratum of S, which
    keeps every stratum's X and Y histograms and breaks only their pairing (the shuffle
    correction of Panzeri et al. 2007, "Correcting for the sampling bias problem in spike
    train information measures", J Neurophysiol). The estimate is 0 in expectation when X and
    Y are independent given S; it is not clipped, so unbiased noise averages out over episodes.
    Where X and Y do depend, it subtracts a bias the data no longer have (about
    ``(|X| - 1)(|Y| - 1) / (2 n_s)`` per stratum): it errs low, never high.
    The permutations draw from a fixed ``seed``: the same samples give the same value.

    Args:
        x: Labels of X, one per sample (the agent's index, for diversity).
        y: Labels of Y, one per sample (the action).
        given: Labels of the condition S, one per sample (the situation).
        shuffles: Permutations averaged for the correction (0: the plug-in value).
        seed: Seed of the permutations.
    """
    x, y, s = (np.unique(np.asarray(v).ravel(), return_inverse=True)[1] for v in (x, y, given))
    if not len(x) == len(y) == len(s):
        raise ValueError("x, y and given must have the same number of samples")
    if len(x) == 0:
        return 0.0
    plugin = _plugin_cmi(x, y, s)
    if shuffles == 0:
        return plugin
    rng = np.random.default_rng(seed)
    by_stratum = np.argsort(s, kind="stable")
    null = np.empty(shuffles)
    for k in range(shuffles):
        shuffled = np.empty_like(x)
        # Sorting by (stratum, random key) permutes uniformly within each stratum's block.
        shuffled[by_stratum] = x[np.lexsort((rng.random(len(x)), s))]
        null[k] = _plugin_cmi(shuffled, y, s)
    return float(plugin - null.mean())


def _plugin_cmi(x: np.ndarray, y: np.ndarray, s: np.ndarray) -> float:
    """Plug-in I(X; Y | S) of non-negative integer labels (nats)."""
    kx, ky = x.max() + 1, y.max() + 1
    xs = s * kx + x
    return _h(xs) + _h(s * ky + y) - _h(xs * ky + y) - _h(s)


def _h(codes: np.ndarray) -> float:
    """Plug-in entropy (nats) of non-negative integer codes."""
    return float(entropy(np.bincount(codes) / len(codes)))


def situation_symbols(obs: np.ndarray, threat_level: float = 0.5) -> np.ndarray:
    """Map ``forest_uav_v0`` observations to a small, interpretable alphabet for I(O; A).

    A plug-in MI estimate over raw 41-dimensional observations would see every row as unique
    and report I(O; A) = H(A). Instead each observation becomes one of 35 situations: the
    direction of the strongest nearby threat (obstacle, no-fly zone or agent; 6 directions or
    none) x the dominant horizontal direction to the target (4 directions or none).
    """
    obs = np.asarray(obs, dtype=np.float64)
    threat = np.maximum.reduce(
        [
            obs[..., OBS_LAYOUT[k]]
            for k in ("obstacle_proximity", "nofly_proximity", "agent_proximity")
        ]
    )
    threat_dir = np.where(threat.max(axis=-1) >= threat_level, threat.argmax(axis=-1), 6)
    td = obs[..., OBS_LAYOUT["target_direction"]][..., :2]
    axis = np.abs(td).argmax(axis=-1)
    sign = np.take_along_axis(td, axis[..., None], axis=-1)[..., 0] < 0
    target_dir = np.where(np.abs(td).max(axis=-1) > 1e-6, 2 * axis + sign, 4)
    return (threat_dir * 5 + target_dir).astype(np.int64)


def entropy_reduction_rate(entropies: list[float] | np.ndarray) -> float:
    """Relative fall of action entropy from the first to the last episode: (H0 - Hn) / H0."""
    h = np.asarray(entropies, dtype=np.float64)
    if len(h) < 2 or h[0] <= 0:
        return 0.0
    return float((h[0] - h[-1]) / h[0])
