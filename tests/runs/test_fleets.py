"""Fleets up to 1,024 agents: the bound, the replay ratio, one training episode of 300 agents."""

import numpy as np
import pytest

from qnm_hw.core.config import TrainConfig, load_config
from qnm_hw.core.errors import ConfigError
from qnm_hw.env.config import ForestConfig
from qnm_hw.hybrid.planner import SHIFT_CHUNK_AGENTS
from qnm_hw.runs.driver import env_spec, make_algorithm, make_env, run_episode
from tests.conftest import assert_clean_user_error


def test_a_fleet_of_1000_agents_is_accepted_by_the_run_config_and_the_forest():
    cfg = load_config("paper", overrides={"env": {"n_agents": 1000, "size": [400, 400, 10]}})
    forest = ForestConfig.from_kwargs(cfg.env.forest_kwargs())
    assert cfg.env.n_agents == forest.n_agents == 1000
    assert load_config("paper", overrides={"env": {"n_agents": 1024}}).env.n_agents == 1024


def test_more_than_1024_agents_are_refused_in_one_line(cli):
    r = cli("show-config", "--preset", "paper", "--set", "env.n_agents=1025")
    assert_clean_user_error(r, "env.n_agents", "1024")
    with pytest.raises(ConfigError, match=r"^n_agents must be in \[1, 1024\], got 1025$"):
        ForestConfig.from_kwargs({"n_agents": 1025})


def test_replay_ratio_grows_the_minibatch_with_the_fleet():
    off = TrainConfig()  # the default: batch_size rows per update, whatever the fleet
    assert [off.batch_for(n) for n in (1, 10, 1000)] == [32, 32, 32]
    kept = TrainConfig(replay_ratio=3.2)  # the paper's 32 rows over 10 agents
    assert [kept.batch_for(n) for n in (5, 10, 100, 1000)] == [32, 32, 320, 3200]
    assert TrainConfig(replay_ratio=3.2, updates_per_step=4).batch_for(1000) == 800
    assert TrainConfig(replay_ratio=3.2, updates_per_step=0).batch_for(1000) == 32


def test_a_training_episode_of_300_agents_runs_env_decisions_and_both_updates(tiny_config):
    # A tiny world holding 300 agents: every part of a step at a fleet's size, in seconds.
    n = 300
    cfg = load_config(
        config_file=tiny_config(episodes=1),
        overrides={
            "env": {"n_agents": n, "size": [24, 24, 5], "max_cycles": 5},
            "neuro": {"demo_episodes": 0},
            "train": {"replay_ratio": 0.2},  # 60 rows per update, not batch_size's 16
        },
    )
    env = make_env(cfg)
    algo = make_algorithm(cfg, env_spec(env))
    drawn = []
    sample = algo.dqn.buffer.sample
    algo.dqn.buffer.sample = lambda rng, k: drawn.append(k) or sample(rng, k)
    engine_rows = []
    probs = algo.planner.engine.probabilities
    algo.planner.engine.probabilities = lambda a: engine_rows.append(len(a)) or probs(a)
    try:
        res = run_episode(env, algo, seed=1, episode=0, explore=True, learn=True)
    finally:
        algo.close()
    m = res.metrics
    assert env.unwrapped.episode_metrics()["steps"] == 5 and np.isfinite(m["return"])
    assert {"neuro_latency_ms", "quantum_latency_ms"} <= set(m)  # both backends decided
    assert drawn == [60] * 5 and m["loss_loss"] > 0  # one 60-row DQN update per step
    assert np.isfinite(m["planner_objective"]) and m["planner_grad_norm"] > 0
    chunk_rows = [69 * min(SHIFT_CHUNK_AGENTS, n - i) for i in range(0, n, SHIFT_CHUNK_AGENTS)]
    assert engine_rows[-len(chunk_rows) :] == chunk_rows  # the REINFORCE step, by chunks
