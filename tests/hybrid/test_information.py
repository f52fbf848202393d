import math

import numpy as np
import pytest
from scipy import stats

from qnm_hw.env.layout import OBS_DIM, OBS_LAYOUT
from qnm_hw.metrics import information as info


def test_entropy_and_kl_known_values():
    assert info.entropy(np.array([0.5, 0.5])) == pytest.approx(math.log(2))
    assert info.entropy(np.array([1.0, 0.0])) == 0.0
    p, q = np.array([0.5, 0.5]), np.array([0.9, 0.1])
    assert info.kl_divergence(p, q) == pytest.approx(0.5 * math.log(0.5 / 0.9) + 0.5 * math.log(5))
    assert info.kl_divergence(p, p) == pytest.approx(0.0)


def test_js_divergence_bounds():
    same = np.tile([0.2, 0.8], (3, 1))
    assert info.js_divergence(same) == pytest.approx(0.0)
    disjoint = np.eye(4)
    assert info.js_divergence(disjoint) == pytest.approx(math.log(4))


def test_mutual_information_independent_vs_copy():
    rng = np.random.default_rng(0)
    x = rng.integers(0, 4, 4000)
    assert info.mutual_information(x, rng.integers(0, 4, 4000)) < 0.01
    assert info.mutual_information(x, x) == pytest.approx(math.log(4), abs=0.01)


def test_situation_symbols_read_threat_and_target():
    obs = np.zeros((2, OBS_DIM), dtype=np.float32)
    obs[0, OBS_LAYOUT["obstacle_proximity"].start + 2] = 0.9  # threat at y+
    obs[0, OBS_LAYOUT["target_direction"]] = [-1.0, 0.0, 0.0]  # target at x-
    s = info.situation_symbols(obs)
    assert s[0] == 2 * 5 + 1
    assert s[1] == 6 * 5 + 4  # no threat, no target


def test_entropy_reduction_rate():
    assert info.entropy_reduction_rate([2.0, 1.5, 1.0]) == pytest.approx(0.5)


def test_uniform_fit_p_is_the_g_test():
    """Known answers, and scipy's own G-test (power_divergence, log-likelihood) row by row."""
    support = np.ones((3, 64), dtype=bool)
    support[2, 16:] = False  # 16 feasible plans
    probs = np.full((3, 64), 1 / 64)
    probs[1] = np.eye(64)[5]  # a point mass: as far from flat as can be
    probs[2] = np.where(support[2], np.linspace(1, 2, 64), 0.0)
    probs[2] /= probs[2].sum()
    p = info.uniform_fit_p(probs, support, shots=500)
    assert p[0] == pytest.approx(1.0) and p[1] < 1e-100
    ref = stats.power_divergence(500 * probs[2, :16], lambda_="log-likelihood").pvalue
    assert p[2] == pytest.approx(ref, rel=1e-9)
    one = np.zeros((1, 64), dtype=bool)
    one[0, 3] = True  # one feasible plan: forced, never flat
    assert info.uniform_fit_p(np.eye(64)[[3]], one, shots=500)[0] == 0.0


def test_uniform_fit_p_of_a_flat_row_is_one_even_below_zero(monkeypatch):
    """A KL of a flat row that round-off puts just below 0 is a p-value of 1, not NaN (chi2.sf
    is 1 below its support, the chdtrc it calls is NaN there)."""
    support = np.ones((2, 8), dtype=bool)
    probs = np.full((2, 8), 1 / 8)
    monkeypatch.setattr(info, "kl_divergence", lambda p, q: np.array([-1e-17, 0.0]))
    assert info.uniform_fit_p(probs, support, shots=500).tolist() == [1.0, 1.0]
    assert stats.chi2.sf(2 * 500 * -1e-17, 7) == 1.0  # the value scipy.stats gives


def test_conditional_mutual_information_known_answers():
    """I(agent; action | situation): 0 for one shared state-conditioned policy, log k for
    agents each keeping their own action, and the shuffle correction removes the plug-in bias."""
    rng = np.random.default_rng(0)
    n = 3000
    agent, situation = rng.integers(0, 10, n), rng.integers(0, 35, n)
    shared = (3 * situation + rng.integers(0, 2, n)) % 9  # every agent: the same policy
    own = agent % 3  # each agent its own constant action, whatever the situation
    plugin = info.conditional_mutual_information(agent, shared, situation, shuffles=0)
    corrected = info.conditional_mutual_information(agent, shared, situation)
    assert plugin > 0.02  # sparse strata read noise as dependence
    assert abs(corrected) < 0.01
    # I = H(own | S) - H(own | agent, S) = H(agent mod 3) - 0. The correction is conservative
    # here: it subtracts the null's bias (about (10 - 1)(3 - 1) / (2 n_s) = 0.1 nats).
    top = float(info.entropy(np.bincount(own) / n))
    assert top - 0.15 < info.conditional_mutual_information(agent, own, situation) < top
    # Deterministic: the permutations draw from a fixed seed.
    assert corrected == info.conditional_mutual_information(agent, shared, situation)


def test_conditional_mutual_information_ignores_diversity_the_state_explains():
    """Agents in different situations act differently under one policy: the across-agent JS
    of their action histograms calls that diversity, the state-conditioned measure does not."""
    rng = np.random.default_rng(1)
    agent = np.repeat(np.arange(4), 500)
    situation = agent * 2 + rng.integers(0, 2, agent.size)  # each agent sees its own region
    action = situation % 9  # one policy of the situation only
    hist = np.stack([np.bincount(action[agent == i], minlength=9) / 500 for i in range(4)])
    assert info.js_divergence(hist) > 1.0
    assert abs(info.conditional_mutual_information(agent, action, situation)) < 1e-9
    with pytest.raises(ValueError, match="same number"):
        info.conditional_mutual_information(agent, action[:-1], situation)
