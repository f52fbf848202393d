"""The bounded attacks lower each policy's own value of its decision more than random noise."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from qnm_hw.algorithms.base import DifferentiablePolicy, scored
from qnm_hw.core.config import load_config
from qnm_hw.evaluation.robustness.attack import (
    attack,
    decisions,
    objective,
    random_corner,
)
from qnm_hw.evaluation.robustness.perceive import HIGH, LOW, RANGE
from qnm_hw.runs.driver import env_spec, make_algorithm, make_env
from tests.runs.conftest import write_tiny

EPS = 0.05


@pytest.fixture(scope="module")
def setting(tmp_path_factory):
    """The tiny config, its env, and observations of two random-action episodes."""
    path = write_tiny(tmp_path_factory.mktemp("attack") / "tiny.toml", episodes=1)
    config = load_config(config_file=path)
    env = make_env(config)
    rng = np.random.default_rng(0)
    obs = []
    for seed in range(2):
        env.reset(seed=seed)
        for _ in range(env.max_cycles):
            obs.append(env.observe_all())
            env.step_array(rng.integers(0, 9, env.n_agents))
    return config, env, obs


def _policy(setting, algo: str) -> DifferentiablePolicy:
    config, env, _ = setting
    cfg = config.model_copy(update={"algo": algo})
    policy = scored(make_algorithm(cfg, env_spec(env)))
    assert policy is not None, algo
    return policy


def _value(policy, x: np.ndarray, target: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return objective(policy, torch.from_numpy(x), target).numpy()


@pytest.mark.parametrize(
    "algo", ["qmix", "vdn", "mappo", "maddpg", "vdn-snn", "vdn-dqn", "hybrid", "prior"]
)
def test_the_attack_lowers_the_policys_value_more_than_random_noise_of_its_budget(setting, algo):
    policy = _policy(setting, algo)
    radius = (EPS * RANGE).astype(np.float32)
    rng = np.random.default_rng(1)
    attacked, noised, nominal = [], [], []
    for o in setting[2]:
        target = decisions(policy, o)
        adv = attack(policy, o, radius, steps=10, queries=64, rng=rng)
        assert (np.abs(adv - o) <= radius + 1e-6).all() and ((adv >= LOW) & (adv <= HIGH)).all()
        attacked.append(_value(policy, adv, target))
        noised.append(_value(policy, random_corner(o, radius, rng), target))
        nominal.append(_value(policy, o, target))
    attacked, noised, nominal = map(np.concatenate, (attacked, noised, nominal))
    assert (attacked <= nominal + 1e-9).all()  # the best iterate is kept: never worse than none
    # The attack's drop in value is positive and over twice random noise's (untrained networks
    # score nearly uniformly, so the values move little; the streams are seeded).
    drop, noise_drop = (nominal - attacked).mean(), (nominal - noised).mean()
    assert drop > 0 and drop > 2 * noise_drop, (algo, drop, noise_drop)


def test_fgsm_is_one_step_to_the_edge_of_the_ball(setting):
    policy = _policy(setting, "mappo")
    o = setting[2][3]
    radius = (EPS * RANGE).astype(np.float32)
    adv = attack(policy, o, radius, steps=1, queries=1, rng=np.random.default_rng(0))
    moved = adv != o
    # Where FGSM moved an element it went the whole radius (or to a bound).
    edge = (
        np.isclose(np.abs(adv - o), radius, atol=1e-6)
        | np.isclose(adv, LOW)
        | np.isclose(adv, HIGH)
    )
    assert moved.any() and edge[moved].all()


def test_an_attack_repeats_for_the_same_seed(setting):
    policy = _policy(setting, "prior")  # black-box: the random search draws from the seed
    o = setting[2][5]
    radius = (EPS * RANGE).astype(np.float32)
    runs = [
        attack(policy, o, radius, steps=10, queries=32, rng=np.random.default_rng(7))
        for _ in range(2)
    ]
    np.testing.assert_array_equal(runs[0], runs[1])
