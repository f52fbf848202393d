"""Bad input to forest_uav_v0 fails early with our error types and a message that helps."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qnm_hw.core.errors import ConfigError, UserError, ValidationError
from qnm_hw.env.forest_uav_v0 import TINY_KWARGS, Scenario, parallel_env, raw_env


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sise": (40, 40, 10)}, "unknown option"),
        ({"size": (3, 3, 3)}, "at least"),
        ({"size": "big"}, "three integers"),
        ({"size": (40, 40)}, "three integers"),
        ({"n_agents": 0}, r"n_agents must be in \[1, 1024\]"),
        ({"n_agents": 1.5}, "n_agents must be an integer"),
        ({"n_agents": True}, "n_agents must be an integer"),
        ({"max_cycles": 0}, "max_cycles"),
        ({"tree_density": 0.9}, "tree_density"),
        ({"tree_density": float("nan")}, "tree_density"),
        ({"render_mode": "human"}, "render_mode"),
        ({"reward_weights": {"colision": 1.0}}, "unknown reward weight"),
        ({"reward_weights": {"collision": -1.0}}, r"finite number in \[0, "),
        # Upper bounds on every count, speed and weight (issue 39): a world that builds.
        ({"n_hot_spots": 10**9}, r"n_hot_spots must be in \[0, 100\]"),
        ({"n_dynamic_obstacles": 10**6}, "n_dynamic_obstacles"),
        ({"n_target_zones": 2**40}, "n_target_zones"),
        ({"v_max": 10**6}, "v_max"),
        ({"max_cycles": 10**12}, "max_cycles"),
        ({"energy_capacity": 1e300}, "energy_capacity"),
        ({"energy_capacity": 10**400}, "energy_capacity must be a finite number"),
        ({"reward_weights": {"coverage": 1e30}}, "reward_weights.coverage"),
        ({"reward_weights": {"energy": float("inf")}}, "reward_weights.energy"),
        ({"world_seed": 2**64}, "world_seed"),
        ({"size": (10**9, 10, 10)}, "size"),
        ({"size": (12, 12, 5), "n_dynamic_obstacles": 9000}, "do not fit"),
        ({"reward_weights": {"target_bonus": 0.5}}, "target_bonus"),
        ({"reward_weights": [1, 2]}, "mapping"),
        ({"v_max": 2, "v_safe": 3}, "v_safe"),
        ({"sensor_radius": 7}, "sensor_radius"),
        ({"energy_capacity": 0}, "energy_capacity"),
        ({"crash_terminates": "yes"}, "crash_terminates"),
        ({"world_seed": -1}, "world_seed"),
        ({"footprint_radius": 4}, "footprint_radius"),
    ],
)
def test_bad_constructor_arguments(kwargs, match):
    with pytest.raises(ConfigError, match=match) as info:
        parallel_env(**kwargs)
    assert "\n" not in str(info.value)


def test_a_world_too_small_for_its_zones_is_a_config_error():
    env = parallel_env(size=(6, 6, 4), n_target_zones=8, n_nofly_zones=8)
    with pytest.raises(ConfigError, match="could not place"):
        env.reset(seed=0)


def test_setting_max_cycles_is_validated():
    env = parallel_env()
    with pytest.raises(ConfigError, match="max_cycles"):
        env.max_cycles = 0
    env.max_cycles = 7
    assert env.max_cycles == 7


def test_scenario_errors():
    with pytest.raises(ConfigError, match="conflict"):
        raw_env.from_scenario(Scenario(size=(12, 12, 6), agents=[(1, 1, 3)]), n_agents=3)
    with pytest.raises(ConfigError, match="outside"):
        raw_env.from_scenario(Scenario(size=(12, 12, 6), agents=[(12, 1, 3)])).reset()
    with pytest.raises(ConfigError, match="solid"):
        raw_env.from_scenario(Scenario(size=(12, 12, 6), agents=[(1, 1, 0)])).reset()
    with pytest.raises(ConfigError, match="distinct"):
        raw_env.from_scenario(Scenario(size=(12, 12, 6), agents=[(1, 1, 3), (1, 1, 3)])).reset()
    with pytest.raises(ConfigError, match="heading"):
        raw_env.from_scenario(
            Scenario(size=(12, 12, 6), agents=[(1, 1, 3)], obstacles=[((2, 2, 3), "up")])
        ).reset()
    with pytest.raises(ConfigError, match="Scenario"):
        raw_env.from_scenario({"size": (12, 12, 6)})


@pytest.fixture
def env():
    e = parallel_env(**TINY_KWARGS)
    e.reset(seed=0)
    return e


@pytest.mark.parametrize(
    ("actions", "match"),
    [
        ({"uav_0": 1}, r"missing \['uav_1'\]"),
        ({"uav_0": 1, "uav_1": 1, "uav_7": 1}, r"unknown \['uav_7'\]"),
        ({"uav_0": 1, "drone": 1}, "unknown"),
        ({"uav_0": 1.0, "uav_1": 1}, "must be an integer"),
        ({"uav_0": float("nan"), "uav_1": 1}, "must be an integer"),
        ({"uav_0": np.float32(2), "uav_1": 1}, "must be an integer"),
        ({"uav_0": True, "uav_1": 1}, "must be an integer"),
        ({"uav_0": "1", "uav_1": 1}, "must be an integer"),
        ({"uav_0": None, "uav_1": 1}, "must be an integer"),
        ({"uav_0": 9, "uav_1": 1}, r"must be in 0\.\.8"),
        ({"uav_0": -1, "uav_1": 1}, r"must be in 0\.\.8"),
        ([1, 1], "must be a dict"),
    ],
)
def test_bad_action_dicts(env, actions, match):
    with pytest.raises(ValidationError, match=match):
        env.step(actions)


def test_numpy_integer_actions_are_accepted(env):
    env.step({"uav_0": np.int64(3), "uav_1": np.array(8, dtype=np.int32)})


def test_actions_for_agents_that_are_done_are_rejected():
    e = raw_env.from_scenario(
        Scenario(size=(12, 12, 6), agents=[(4, 6, 3), (8, 8, 3)], solid=[(5, 6, 3)]),
        crash_terminates=True,
    )
    e.reset(seed=0)
    e.step({"uav_0": 1, "uav_1": 0})  # uav_0 crashes into the solid
    with pytest.raises(ValidationError, match=r"already done \['uav_0'\]"):
        e.step({"uav_0": 0, "uav_1": 0})


@pytest.mark.parametrize(
    ("actions", "match"),
    [
        (np.array([1, 2, 3]), "shape"),
        (np.array([[1, 2]]), "shape"),
        (np.array([1.0, 2.0]), "integers"),
        (np.array([np.nan, 1.0]), "integers"),
        (np.array([1, 9]), r"in 0\.\.8"),
        (np.array([-1, 0]), r"in 0\.\.8"),
        (np.array([True, False]), "integers"),
    ],
)
def test_bad_step_array_actions(env, actions, match):
    with pytest.raises(ValidationError, match=match):
        env.step_array(actions)


def test_calls_out_of_order_and_bad_reset_arguments():
    e = parallel_env(**TINY_KWARGS)
    for call in (
        lambda: e.step({}),
        lambda: e.step_array(np.zeros(2, int)),
        e.state,
        e.observe_all,
        e.episode_metrics,
        e.trajectory,
    ):
        with pytest.raises(ValidationError, match="reset"):
            call()
    for seed in (-1, 1.5, "7"):
        with pytest.raises(ValidationError, match="seed"):
            e.reset(seed=seed)
    with pytest.raises(ValidationError, match="options"):
        e.reset(options=[1])
    with pytest.raises(ValidationError, match="unknown agent"):
        e.observation_space("uav_9")
    e.reset(seed=0)
    with pytest.raises(ValidationError, match="render_mode"):
        e.render()


AGENT_NAMES = st.sampled_from(["uav_0", "uav_1", "uav_2", "uav_10", "", "UAV_0", "x"])
VALUES = st.one_of(
    st.integers(min_value=-3, max_value=12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.none(),
    st.text(max_size=2),
    st.integers(min_value=0, max_value=8).map(np.int16),
    st.integers(min_value=-2, max_value=10).map(np.int64),
    st.floats(width=32).map(np.float32),
)


@settings(
    max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(actions=st.dictionaries(AGENT_NAMES, VALUES, max_size=4))
def test_fuzzed_action_dicts_are_either_valid_or_rejected_cleanly(actions):
    e = parallel_env(**TINY_KWARGS)
    e.reset(seed=1)
    valid = set(actions) == {"uav_0", "uav_1"} and all(
        not isinstance(v, bool | np.bool_) and isinstance(v, int | np.integer) and 0 <= int(v) <= 8
        for v in actions.values()
    )
    if valid:
        obs, rew, term, trunc, infos = e.step(actions)
        assert set(obs) == {"uav_0", "uav_1"}
        assert all(np.isfinite(r) for r in rew.values())
        assert all(set(i) >= {"cost", "violation"} for i in infos.values())
    else:
        with pytest.raises(UserError) as err:
            e.step(actions)
        assert isinstance(err.value, ValidationError)
        assert "\n" not in str(err.value)


@settings(max_examples=60, deadline=None)
@given(
    seq=st.lists(
        st.lists(st.integers(min_value=0, max_value=8), min_size=2, max_size=2),
        min_size=1,
        max_size=40,
    ),
    seed=st.integers(min_value=0, max_value=2**31),
    crash=st.booleans(),
)
def test_fuzzed_valid_action_sequences_never_crash_and_keep_invariants(seq, seed, crash):
    e = parallel_env(crash_terminates=crash, **TINY_KWARGS)
    e.reset(seed=seed)
    for acts in seq:
        if not e.agents:
            break
        obs, rew, term, trunc, infos = e.step(
            {a: acts[e.possible_agents.index(a)] for a in e.agents}
        )
        live = e.positions[[e.possible_agents.index(a) for a in e.agents]]
        assert len({tuple(p) for p in live}) == len(live)  # never two UAVs in one cell
        assert not e.world.solid[tuple(live.T)].any()  # never inside a solid
        for o in obs.values():
            assert e.observation_space("uav_0").contains(o)
        for i in infos.values():
            assert i["cost"] in (0.0, 1.0) and (i["cost"] == 1.0) == (i["violation"] != 0)
