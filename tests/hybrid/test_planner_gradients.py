import numpy as np
import pytest

from qnm_hw.hybrid.planner import SHIFT_CHUNK_AGENTS, make_planner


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


def _steps_by_chunk(n, chunks, make_obs):
    """The parameter-shift step of the same planner once per ``shift_chunk``, and the row
    counts of every engine call it made."""
    obs = make_obs(n, seed=8)
    rewards = np.random.default_rng(3).normal(size=(n, 64))
    steps, calls = [], []
    for shift_chunk in chunks:
        pl = make_planner("qaoa", n_agents=n, seed=4)
        pl.params = pl.params + np.random.default_rng(5).normal(0, 0.3, pl.params.shape)
        pl.shift_chunk = shift_chunk
        real = pl.engine.probabilities
        pl.engine.probabilities = lambda rows, real=real: calls.append(len(rows)) or real(rows)
        info = pl.step(obs, rewards, method="parameter-shift")
        steps.append((pl.params, pl.params_prev, info))
    return steps, calls


FIELDS = ("objective", "expected_reward", "kl", "temporal", "grad_norm")


def test_parameter_shift_step_of_a_small_fleet_is_the_unchunked_one_bit_for_bit(make_obs):
    # The paper's 10 agents are one engine call with the default chunk, as before chunking:
    # the same bits (the paper preset's results stay valid).
    assert SHIFT_CHUNK_AGENTS >= 10
    steps, calls = _steps_by_chunk(10, (None, SHIFT_CHUNK_AGENTS), make_obs)
    assert calls == [10 * 69, 10 * 69]
    (p0, prev0, i0), (p1, prev1, i1) = steps
    assert np.array_equal(p0, p1) and np.array_equal(prev0, prev1)
    for field in FIELDS:
        assert np.array_equal(getattr(i0, field), getattr(i1, field)), field


def test_parameter_shift_step_of_a_fleet_goes_by_chunks_of_agents(make_obs):
    # 150 agents: chunks of 64, 64 and 22 agents, equal to the one call to round-off.
    steps, calls = _steps_by_chunk(150, (None, SHIFT_CHUNK_AGENTS), make_obs)
    assert calls == [150 * 69, 64 * 69, 64 * 69, 22 * 69]
    (p0, prev0, i0), (p1, prev1, i1) = steps
    assert np.array_equal(prev0, prev1)
    np.testing.assert_allclose(p1, p0, rtol=0, atol=1e-13)
    for field in FIELDS:
        np.testing.assert_allclose(getattr(i1, field), getattr(i0, field), rtol=1e-12, atol=1e-13)
