"""Disturbances of the real dynamics: actuator noise, wind, faster obstacles (robustness)."""

from __future__ import annotations

import numpy as np
import pytest

from qnm_hw.core.errors import ConfigError
from qnm_hw.env import forest_uav_v0
from qnm_hw.env.config import TINY_KWARGS
from qnm_hw.env.world import DIR_VEC


def _episode(actions_of, seed: int = 3, **options):
    """(observations, rewards, executed actions, env) of one episode driven by ``actions_of``."""
    env = forest_uav_v0.parallel_env(**{**TINY_KWARGS, **options})
    env.reset(seed=seed)
    obs, rews, executed = [env.observe_all()], [], []
    rng = np.random.default_rng(0)
    for _ in range(env.max_cycles):
        o, r, _, term, trunc = env.step_array(actions_of(rng, env))
        obs.append(o)
        rews.append(r)
        executed.append(env.executed_actions)
        if (term | trunc).all():
            break
    return np.stack(obs), np.stack(rews), np.stack(executed), env


def _random_actions(rng, env):
    return rng.integers(0, 9, env.n_agents)


def test_disturbances_at_zero_strength_are_the_undisturbed_episode():
    base = _episode(_random_actions)
    off = _episode(_random_actions, actuator_noise=0.0, wind=0.0, disturbance_seed=99)
    np.testing.assert_array_equal(base[0], off[0])
    np.testing.assert_array_equal(base[1], off[1])
    em = off[3].episode_metrics()
    assert em["actuator_slips"] == 0 and em["wind_drifts"] == 0


def test_actuator_noise_slips_at_rate_p_and_executes_another_action():
    chosen: list[np.ndarray] = []

    def act(rng, env):
        chosen.append(rng.integers(0, 9, env.n_agents))
        return chosen[-1]

    slipped, steps = 0, 0
    for seed in range(12):
        chosen.clear()
        _, _, executed, env = _episode(act, seed=seed, actuator_noise=0.3)
        differ = executed != np.stack(chosen)
        slipped += int(differ.sum())
        steps += differ.size
        assert env.episode_metrics()["actuator_slips"] == int(differ.sum())
    rate = slipped / steps  # 720 agent-steps: SD of the rate 0.017
    assert abs(rate - 0.3) < 0.06, rate


def test_actuator_noise_repeats_for_the_same_seed_and_differs_for_another():
    a = _episode(_random_actions, actuator_noise=0.5, disturbance_seed=1)
    b = _episode(_random_actions, actuator_noise=0.5, disturbance_seed=1)
    c = _episode(_random_actions, actuator_noise=0.5, disturbance_seed=2)
    np.testing.assert_array_equal(a[2], b[2])
    assert (a[2] != c[2]).any()


def test_wind_pushes_airborne_agents_downwind_into_free_cells_only():
    hover = lambda rng, env: np.zeros(env.n_agents, dtype=np.int64)  # noqa: E731
    env = forest_uav_v0.parallel_env(**{**TINY_KWARGS, "wind": 1.0, "wind_direction": "x+"})
    env.reset(seed=5)
    before = env.positions
    for _ in range(6):
        prev = env.positions
        env.step_array(hover(None, env))
        step = env.positions - prev
        # Hovering agents move only by the wind: one cell along x+, or not at all (blocked).
        assert all(tuple(d) in ((1, 0, 0), (0, 0, 0)) for d in step), step
    assert (env.positions[:, 0] > before[:, 0]).any()
    em = env.episode_metrics()
    assert em["wind_drifts"] > 0 and em["collisions"] == 0
    assert np.array_equal(DIR_VEC[0], [1, 0, 0])


def test_faster_obstacles_move_that_many_cells_per_step():
    hover = lambda rng, env: np.zeros(env.n_agents, dtype=np.int64)  # noqa: E731
    for speed, allowed in ((0, {0}), (2, {0, 2})):
        env = forest_uav_v0.parallel_env(**{**TINY_KWARGS, "obstacle_speed": speed})
        env.reset(seed=1)
        moved = set()
        for _ in range(10):
            prev = env.obstacle_positions
            env.step_array(hover(None, env))
            moved |= set(np.abs(env.obstacle_positions - prev).sum(axis=1).tolist())
        assert moved <= allowed and (speed == 0 or 2 in moved), (speed, moved)


@pytest.mark.parametrize(
    "bad",
    [
        {"actuator_noise": 1.5},
        {"wind": -0.1},
        {"wind": float("nan")},
        {"wind_direction": "up"},
        {"obstacle_speed": 17},
        {"disturbance_seed": -1},
    ],
)
def test_bad_disturbance_options_are_one_line_config_errors(bad):
    with pytest.raises(ConfigError) as err:
        forest_uav_v0.parallel_env(**{**TINY_KWARGS, **bad})
    assert "\n" not in str(err.value) and next(iter(bad)) in str(err.value)
