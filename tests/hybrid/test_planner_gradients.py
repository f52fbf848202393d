import numpy as np
import pytest

from qnm_hw.hybrid.planner import make_planner


def finite_difference(planner, obs, agent, param, h=1e-6):
    base = planner.params.copy()
    try:
        planner.params = base.copy()
        planner.params[agent, param] += h
        jp = planner.objective(obs)[agent]
        planner.params = base.copy()
        planner.params[agent, param] -= h
        jm = planner.objective(obs)[agent]
    finally:
        planner.params = base
    return (jp - jm) / (2 * h)


@pytest.mark.parametrize("kind", ["qaoa", "vqc"])
def test_parameter_shift_matches_autograd_and_finite_differences(kind, make_obs):
    obs = make_obs(4, seed=5)
    pl = make_planner(kind, n_agents=4, seed=1)
    pl.params = pl.params + np.random.default_rng(2).normal(0, 0.3, pl.params.shape)
    pl.params_prev = pl.params - 0.05  # temporal penalty contributes too
    g_auto, info = pl.gradient(obs)
    g_ps, _ = pl.gradient(obs, method="parameter-shift")
    np.testing.assert_allclose(g_ps, g_auto, atol=1e-10)
    for agent, param in [(0, 0), (1, 11), (3, 23), (2, 7)]:
        fd = finite_difference(pl, obs, agent, param)
        assert g_auto[agent, param] == pytest.approx(fd, abs=1e-6)
    assert set(info) >= {"objective", "expected_reward", "kl", "temporal"}


def test_parameter_shift_on_aer_statevector_in_one_call(sv_backend, monkeypatch, make_obs):
    obs = make_obs(10, seed=6)
    pl = make_planner("qaoa", n_agents=10)
    calls = []
    real = type(sv_backend)._run_probabilities

    def spy(self, items):
        calls.append([vals.shape for _, vals in items])
        return real(self, items)

    monkeypatch.setattr(type(sv_backend), "_run_probabilities", spy)
    g_aer, _ = pl.gradient(obs, method="parameter-shift", backend=sv_backend)
    g_auto, _ = pl.gradient(obs)
    np.testing.assert_allclose(g_aer, g_auto, atol=1e-9)
    assert calls == [[(10 * (2 * 34 + 1), 34)]]  # every shifted circuit of every agent at once


def test_sampled_parameter_shift_is_unbiased_within_shot_noise(sv_backend, make_obs):
    # E[R] is linear in p, so its sampled parameter-shift gradient is unbiased; the KL term's
    # plug-in gradient (log p of sampled p) is not, hence kl_weight = 0 here.
    obs = make_obs(2, seed=7)
    pl = make_planner("qaoa", n_agents=2, kl_weight=0.0)
    g_auto, _ = pl.gradient(obs)
    g_shots, _ = pl.gradient(obs, method="parameter-shift", backend=sv_backend, shots=20000)
    assert np.abs(g_shots - g_auto).max() < 0.15 * np.abs(g_auto).max() + 0.05


def test_temporal_penalty_gradient_and_lr_step(make_obs):
    obs = make_obs(3, seed=8)
    pl = make_planner("qaoa", n_agents=3, kl_weight=0.0, temporal_weight=0.5, lr=0.01)
    pl.params_prev = pl.params - 0.1
    zero_r = np.zeros((3, 64))
    g, info = pl.gradient(obs, rewards=zero_r)
    np.testing.assert_allclose(g, -2 * 0.5 * 0.1 * np.ones_like(g), atol=1e-12)
    np.testing.assert_allclose(info["temporal"], 0.5 * 24 * 0.01)  # lambda ||d theta||^2
    before = pl.params.copy()
    pl.step(obs, rewards=zero_r)
    np.testing.assert_allclose(pl.params, before + 0.01 * g)
    np.testing.assert_allclose(pl.params_prev, before)
