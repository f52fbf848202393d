"""forest_uav_v0 against PettingZoo's own checkers, plus determinism and episode semantics."""

from __future__ import annotations

import importlib
import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

from qnm_hw.env import forest_uav_v0 as F
from qnm_hw.env.layout import N_ACTIONS, OBS_DIM

# pettingzoo.test re-exports a function named state_test that shadows its module.
state_test = importlib.import_module("pettingzoo.test.state_test")


def _strict(fn, *args, **kwargs):
    """Run a PettingZoo checker with every warning turned into a failure."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return fn(*args, **kwargs)


def test_parallel_api_default_env():
    _strict(parallel_api_test, F.parallel_env(), num_cycles=60)


def test_parallel_api_tiny_env_long_episode():
    _strict(parallel_api_test, F.parallel_env(**F.TINY_KWARGS), num_cycles=300)


def test_parallel_api_with_crash_termination_shrinks_agents():
    env = F.parallel_env(crash_terminates=True, **F.TINY_KWARGS)
    _strict(parallel_api_test, env, num_cycles=300)


@pytest.mark.parametrize("world_seed", [0, None])
def test_parallel_seed_test(world_seed):
    _strict(parallel_seed_test, lambda: F.parallel_env(world_seed=world_seed, **_tiny_no_ws()))


def _tiny_no_ws():
    return {k: v for k, v in F.TINY_KWARGS.items() if k != "world_seed"}


def test_aec_api_test():
    _strict(api_test, F.env(**F.TINY_KWARGS), num_cycles=100)


def test_aec_state_space_and_state():
    e = F.env(**F.TINY_KWARGS)
    _strict(state_test.test_state_space, e)
    _strict(state_test.test_state, e, 40)


def test_module_surface():
    assert F.ENV_ID == "forest_uav_v0"
    env = F.parallel_env()
    assert isinstance(env, F.raw_env)
    assert env.metadata["name"] == "forest_uav_v0"
    assert env.possible_agents == [f"uav_{i}" for i in range(10)]
    assert env.max_cycles == 50  # the paper's trajectory figure: 50 timesteps
    assert env.observation_space("uav_3").shape == (OBS_DIM,)
    assert env.observation_space("uav_3").dtype == np.float32
    assert env.action_space("uav_3").n == N_ACTIONS
    assert env.observation_space("uav_0") is not env.observation_space("uav_1")  # seedable apart


def _rollout(env, seed, steps, actions_seed=7):
    rng = np.random.default_rng(actions_seed)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        if not env.agents:
            break
        acts = {a: int(rng.integers(N_ACTIONS)) for a in env.agents}
        out.append(env.step(acts))
    return out


@pytest.mark.parametrize("world_seed", [0, None])
def test_reset_seed_fully_determines_the_episode(world_seed):
    a = _rollout(F.parallel_env(world_seed=world_seed), seed=11, steps=50)
    b = _rollout(F.parallel_env(world_seed=world_seed), seed=11, steps=50)
    assert len(a) == len(b) == 51
    for x, y in zip(a, b, strict=True):
        assert data_equivalence(x, y)


def test_different_seeds_give_different_episodes():
    env = F.parallel_env()
    o1, _ = env.reset(seed=1)
    o2, _ = env.reset(seed=2)
    assert not np.array_equal(o1["uav_0"], o2["uav_0"])


def test_random_worlds_change_with_the_seed_and_fixed_world_does_not():
    env = F.parallel_env(world_seed=None)
    env.reset(seed=1)
    w1 = env.unwrapped.world.solid.copy()
    env.reset(seed=2)
    assert not np.array_equal(w1, env.unwrapped.world.solid)
    fixed = F.parallel_env()
    fixed.reset(seed=1)
    s1 = fixed.world.solid.copy()
    fixed.reset(seed=2)
    assert np.array_equal(s1, fixed.world.solid)


def test_truncation_at_max_cycles_and_episode_metrics():
    env = F.parallel_env(
        max_cycles=5, **{k: v for k, v in F.TINY_KWARGS.items() if k != "max_cycles"}
    )
    env.reset(seed=3)
    for t in range(5):
        obs, rew, term, trunc, infos = env.step({a: 0 for a in env.agents})
        assert all(trunc.values()) == (t == 4)
        assert not any(term.values())
    assert env.agents == []
    # The final infos are as flat as every other step's (TorchRL stacks them into tensors).
    assert infos["uav_0"].keys() == {"cost", "violation"}
    m = env.episode_metrics()
    assert m["steps"] == 5
    assert set(m["violations"]) == set(env.possible_agents)
    assert set(m["violations"]["uav_0"]) == {"collision", "nofly", "velocity"}
    assert 0.0 <= m["coverage_fraction"] <= 1.0
    with pytest.raises(F.ValidationError, match="call reset"):
        env.step({})


def test_step_array_matches_dict_api():
    d = F.parallel_env(**F.TINY_KWARGS)
    a = F.parallel_env(**F.TINY_KWARGS)
    od, _ = d.reset(seed=5)
    a.reset(seed=5)
    assert np.array_equal(a.observe_all(), np.stack([od[x] for x in d.possible_agents]))
    rng = np.random.default_rng(0)
    for _ in range(30):
        acts = rng.integers(0, N_ACTIONS, size=2)
        obs, rew, cost, term, trunc = a.step_array(acts)
        od, rd, td, ud, infos = d.step(dict(zip(d.possible_agents, acts.tolist(), strict=True)))
        assert obs.shape == (2, OBS_DIM) and obs.dtype == np.float32
        for i, name in enumerate(d.possible_agents):
            assert np.array_equal(od[name], obs[i])
            assert rd[name] == rew[i]
            assert infos[name]["cost"] == cost[i]
            assert td[name] == term[i] and ud[name] == trunc[i]


def test_returned_observations_are_not_overwritten_by_later_steps():
    env = F.parallel_env(**F.TINY_KWARGS)
    obs0, _ = env.reset(seed=0)
    keep = obs0["uav_0"].copy()
    env.step({a: 1 for a in env.agents})
    assert np.array_equal(obs0["uav_0"], keep)


def test_state_has_documented_size_and_bounds():
    env = F.parallel_env()
    env.reset(seed=0)
    s = env.state()
    assert s.shape == env.state_space.shape == (9 * 10 + 3 * 8 + 4 + 2,)
    assert env.state_space.contains(s)
    # Agent 0's block: position / (size - 1), then velocity, landed, energy, alive.
    pos = env.trajectory()[0, 0]
    assert np.allclose(s[0:3], pos / (np.array([40, 40, 10]) - 1))
    assert s[7] == 1.0 and s[8] == 1.0  # full energy, alive
    assert s[-1] == 0.0  # t / max_cycles
