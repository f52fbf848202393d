"""SND: every agent's policy on the same observations, corrected for each policy's own noise."""

from __future__ import annotations

import numpy as np
import pytest

from qnm_hw.algorithms.base import ActResult
from qnm_hw.algorithms.reference import PriorPolicy, RandomPolicy
from qnm_hw.env.config import TINY_KWARGS
from qnm_hw.runs.diversity import DiversityProbe, excess_disagreement
from qnm_hw.runs.driver import env_spec, make_env, run_episode
from qnm_hw.testing.conformance import tiny_config

N = 4


def test_excess_disagreement_known_answers():
    alive = np.ones(N, dtype=bool)
    shared = np.tile(np.array([3, 1, 4, 1]), (N, 1))  # every agent acts alike on o_j
    assert (excess_disagreement(shared, shared, alive) == 0).all()
    own = np.tile(np.arange(N)[:, None], (1, N))  # agent i always does action i
    d = excess_disagreement(own, own, alive)
    assert d.shape == (N * (N - 1),) and (d == 1).all()
    alive[2] = False  # agent 2's observation is not real: no pair on it
    assert excess_disagreement(own, own, alive).shape == ((N - 1) * (N - 1),)  # j alive, i != j
    # One stochastic policy shared by all: agents disagree as often as two draws of one do.
    rng = np.random.default_rng(0)
    draws = [rng.integers(0, 3, (4000, N, N)) for _ in range(2)]
    alive = np.ones(N, dtype=bool)
    d = np.concatenate([excess_disagreement(a, b, alive) for a, b in zip(*draws, strict=True)])
    assert abs(d.mean()) < 0.01
    # Two policies: E[D] is half the squared L2 distance of their distributions.
    p, q = np.array([0.8, 0.2]), np.array([0.2, 0.8])
    half = [np.where(rng.random((4000, 2, 2)) < np.array([[p[0]], [q[0]]]), 0, 1) for _ in "ab"]
    d = np.concatenate(
        [excess_disagreement(a, b, np.ones(2, bool)) for a, b in zip(*half, strict=True)]
    )
    assert d.mean() == pytest.approx(0.5 * np.sum((p - q) ** 2), abs=0.02)


class OwnAction(RandomPolicy):
    """Agent i always takes action i, whatever it sees: as diverse as policies get."""

    def act(self, obs, *, explore):
        n, k = len(obs), self.spec.n_actions
        return ActResult(np.arange(n, dtype=np.int64) % k, np.eye(k)[np.arange(n) % k])


def _episode(cls, seed=0, probe=True):
    kw = dict(TINY_KWARGS)
    size, _, _ = kw.pop("size"), kw.pop("n_agents"), kw.pop("max_cycles")
    env_table = {"size": list(size), "n_agents": N, "max_cycles": 10, "options": kw}
    config = tiny_config(cls.name, env=env_table)
    env = make_env(config)
    spec = env_spec(env)
    algo, second = cls(config, spec), cls(config, spec)
    watcher = DiversityProbe(second, episode=0, every=1) if probe else None
    return run_episode(
        env, algo, seed=seed, episode=0, explore=False, learn=False, record=True, probe=watcher
    )


@pytest.mark.parametrize(("cls", "expected"), [(PriorPolicy, 0.0), (OwnAction, 1.0)])
def test_probe_on_real_episodes_knows_shared_and_separate_policies(cls, expected):
    assert _episode(cls).metrics["snd"] == expected


def test_a_random_policy_is_one_policy_and_the_probe_leaves_the_episode_alone():
    """Random agents disagree all the time, but as often as two draws of one agent do; the
    evaluated episode (its own RNG included) is the same with or without the probe."""
    values = [_episode(RandomPolicy, seed=s).metrics["snd"] for s in range(6)]
    assert abs(np.mean(values)) < 0.05
    with_probe, without = _episode(RandomPolicy, seed=1), _episode(RandomPolicy, 1, probe=False)
    assert np.array_equal(with_probe.trace["actions"], without.trace["actions"])
    assert "snd" not in without.metrics
