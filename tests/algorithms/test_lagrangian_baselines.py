"""The Lagrangian baselines: shaped rewards r - lambda c, and the hybrid's dual-ascent step."""

from __future__ import annotations

import numpy as np
import pytest

from qnm_hw.algorithms.base import Transition
from qnm_hw.algorithms.lagrangian import CostLagrangian
from qnm_hw.algorithms.registry import load_algorithm
from qnm_hw.core.config import load_config
from qnm_hw.runs.driver import env_spec, make_algorithm, make_env


def _step(costs, rewards=(1.0, 1.0), alive=(True, True)):
    z = np.zeros((2, 3))
    return Transition(
        obs=z,
        state=np.zeros(4),
        actions=np.zeros(2, np.int64),
        rewards=np.array(rewards),
        costs=np.array(costs, dtype=float),
        next_obs=z,
        next_state=np.zeros(4),
        terminated=np.zeros(2, bool),
        truncated=np.zeros(2, bool),
        alive=np.array(alive),
    )


def test_dual_ascent_known_answer_and_clamp():
    safety = load_config("demo").safety.model_copy(
        update={"delta": 0.1, "lagrange_lr": 0.5, "lagrange_max": 2.0}
    )
    lag = CostLagrangian(safety, n_agents=2)
    for _ in range(10):  # 10 steps, 2 agents, 5 violations in 20 agent-steps: rate 0.25
        lag.shape(_step([1.0, 0.0] if _ % 2 else [0.0, 0.0]))
    # excess = (0.25 - 0.1) * (20 / 2) = 1.5 -> lambda = 0 + 0.5 * 1.5
    assert lag.end_episode() == pytest.approx(0.75)
    shaped = lag.shape(_step([1.0, 0.0], rewards=(2.0, 3.0)))
    np.testing.assert_allclose(shaped.rewards, [2.0 - 0.75, 3.0])  # r - lambda c
    for _ in range(50):
        lag.shape(_step([1.0, 1.0]))
    assert lag.end_episode() == 2.0  # clamped at lagrange_max
    for _ in range(5):  # no cost at all: the multiplier falls, never below 0
        for _ in range(50):
            lag.shape(_step([0.0, 0.0]))
        lag.end_episode()
    assert lag.value == 0.0


def test_dead_agents_do_not_count_towards_the_budget():
    safety = load_config("demo").safety.model_copy(update={"delta": 0.0, "lagrange_lr": 1.0})
    lag = CostLagrangian(safety, n_agents=2)
    lag.shape(_step([1.0, 1.0], alive=(True, False)))
    # one alive agent-step with cost 1: rate 1, T = 1 / 2 agent -> excess 0.5
    assert lag.end_episode() == pytest.approx(0.5)


@pytest.mark.parametrize("algo", ["qmix-lag", "mappo-lag"])
def test_lagrangian_baselines_keep_the_unmodified_hyperparameters(tiny_config, algo):
    cfg = tiny_config(algo, 1)
    env = make_env(cfg)
    a = make_algorithm(cfg, env_spec(env))
    base = load_algorithm(algo.removesuffix("-lag"))
    assert type(a.hp) is base.Config and a.hp == base.Config() and a.name == algo
    a.close()
    env.close()
