import json

import numpy as np
import pytest

from qnm_hw.core.errors import FileFormatError, ValidationError
from qnm_hw.env.layout import OBS_DIM, OBS_LAYOUT
from qnm_hw.hybrid.planner import (
    QAOAPlanner,
    VQCPlanner,
    make_planner,
    mask_distribution,
)


def blocked_obs(n=10):
    rng = np.random.default_rng(11)
    obs = rng.uniform(0.0, 0.8, (n, OBS_DIM)).astype(np.float32)
    obs[:, OBS_LAYOUT["obstacle_proximity"]] = 0.0
    obs[:, OBS_LAYOUT["nofly_proximity"]] = 0.0
    obs[:, OBS_LAYOUT["agent_proximity"]] = 0.0
    obs[:, OBS_LAYOUT["obstacle_proximity"].start] = 0.75  # x+ blocked for everyone
    return obs


def test_infeasible_plans_get_exactly_zero_probability():
    pl = QAOAPlanner()
    obs = blocked_obs()
    pi = pl.distribution(obs)
    feasible = pl.prepare(obs).feasible
    assert np.all(pi[~feasible] == 0.0)
    np.testing.assert_allclose(pi.sum(axis=1), 1.0)
    raw = pl.engine.probabilities(pl.angles(obs))
    assert raw[~feasible].sum() > 0  # the mask, not the circuit, did it


def test_backend_sampling_is_one_call_for_all_agents_and_never_infeasible(sv_backend, monkeypatch):
    pl = QAOAPlanner(seed=3)
    obs = blocked_obs()
    calls = []
    real = type(sv_backend)._run_counts

    def spy(self, items, shots):
        calls.append(([vals.shape for _, vals in items], list(shots)))
        return real(self, items, shots)

    monkeypatch.setattr(type(sv_backend), "_run_counts", spy)
    s = pl.sample(obs, sv_backend, shots=500)
    assert calls == [([(10, 34)], [500])]
    assert s.counts.shape == (10, 64) and np.all(s.counts.sum(axis=1) == 500)
    assert np.all(s.feasible[np.arange(10), s.z])
    assert np.all(s.probs[~s.feasible] == 0)


def test_fallback_is_uniform_over_feasible_when_no_feasible_shot():
    probs = np.zeros((2, 64))
    probs[:, 0] = 1.0
    feasible = np.zeros((2, 64), bool)
    feasible[0, [3, 5]] = True
    feasible[1, [0, 9]] = True
    pi, fallback = mask_distribution(probs, feasible)
    np.testing.assert_array_equal(fallback, [True, False])
    np.testing.assert_allclose(pi[0, [3, 5]], [0.5, 0.5])
    np.testing.assert_allclose(pi[1, 0], 1.0)


def test_exact_sampling_follows_the_distribution(make_obs):
    pl = QAOAPlanner(n_agents=1, seed=0)
    obs = make_obs(1, seed=4)
    pi = pl.distribution(obs)[0]
    zs = np.array([pl.sample(obs).z[0] for _ in range(3000)])
    freq = np.bincount(zs, minlength=64) / len(zs)
    assert np.abs(freq - pi).max() < 0.04


def test_training_steps_raise_the_objective(make_obs):
    obs = make_obs(10, seed=2)
    pl = QAOAPlanner(lr=0.05)
    start = pl.objective(obs)
    for _ in range(30):
        pl.step(obs)
    assert np.mean(pl.objective(obs) - start) > 0.0
    assert np.all(np.isfinite(pl.params))


def test_state_dict_is_json_and_round_trips(make_obs):
    obs = make_obs(10, seed=1)
    pl = QAOAPlanner(seed=5)
    pl.step(obs)
    state = json.loads(json.dumps(pl.state_dict()))
    other = QAOAPlanner(seed=99)
    other.load_state_dict(state)
    np.testing.assert_array_equal(other.params, pl.params)
    np.testing.assert_array_equal(other.params_prev, pl.params_prev)
    np.testing.assert_array_equal(other.sample(obs).z, pl.sample(obs).z)


def test_bad_state_and_wrong_planner_are_refused():
    pl = QAOAPlanner()
    state = pl.state_dict()
    with pytest.raises(FileFormatError, match="format"):
        pl.load_state_dict({"format": "other"})
    with pytest.raises(FileFormatError, match="version"):
        pl.load_state_dict({**state, "version": 99})
    with pytest.raises(FileFormatError, match="params"):
        pl.load_state_dict({**state, "params": [[0.0] * 3]})
    with pytest.raises(ValidationError, match="vqc"):
        VQCPlanner().load_state_dict(state)


def test_vqc_is_selectable_with_the_same_interface(sv_backend, make_obs):
    pl = make_planner("vqc")
    obs = make_obs(10, seed=3)
    assert isinstance(pl, VQCPlanner) and pl.num_params == 24
    assert pl.distribution(obs).shape == (10, 64)
    assert pl.sample(obs, sv_backend, shots=100).z.shape == (10,)
    with pytest.raises(ValidationError, match="qaoa"):
        make_planner("dqn")


def test_wrong_agent_count_rewards_and_prior_are_refused(make_obs):
    pl = QAOAPlanner(n_agents=10)
    with pytest.raises(ValidationError, match="10 agents"):
        pl.distribution(make_obs(3))
    obs = make_obs(10)
    with pytest.raises(ValidationError, match="rewards"):
        pl.gradient(obs, rewards=np.zeros((10, 8)))
    with pytest.raises(ValidationError, match="prior"):
        pl.gradient(obs, prior=np.full((10, 64), 0.5))
    with pytest.raises(ValidationError, match="method"):
        pl.gradient(obs, method="spsa")
