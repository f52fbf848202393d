"""Every registered algorithm passes the algorithm seam's conformance check, which bites."""

import numpy as np
import pytest

from qnm_hw.algorithms.base import ActResult
from qnm_hw.algorithms.reference import RandomPolicy
from qnm_hw.algorithms.registry import algorithm_names
from qnm_hw.testing.conformance import check_algorithm
from tests.conftest import ROOT


@pytest.mark.parametrize("name", algorithm_names())
def test_registered_algorithm_conforms(name):
    check_algorithm(name)


@pytest.mark.parametrize("doc", ["README.md", "docs/baselines.md"])
def test_the_users_algorithm_lists_name_every_registered_algorithm(doc):
    text = (ROOT / doc).read_text(encoding="utf-8")
    missing = [n for n in algorithm_names() if f"`{n}`" not in text]
    assert not missing, f"{doc} does not list {missing}"


@pytest.mark.parametrize("name", ["mappo+shield", "qmix+shield", "maddpg+shield", "random+shield"])
def test_a_shielded_row_conforms(name):
    check_algorithm(name)


class ForgetsItsCheckpoint(RandomPolicy):
    def restore(self, ckpt):
        pass


class UnseededGreedy(RandomPolicy):
    def __init__(self, config, spec):
        super().__init__(config, spec)
        self.rng = np.random.default_rng()  # OS entropy: not a function of the config


class FlatProbabilities(RandomPolicy):
    def act(self, obs, *, explore):
        res = super().act(obs, explore=explore)
        return ActResult(res.actions, np.ones(len(obs)))


@pytest.mark.parametrize(
    "cls, broken",
    [
        (ForgetsItsCheckpoint, "restored checkpoint acts differently"),
        (UnseededGreedy, "greedy actions differ"),
        (FlatProbabilities, "probs shape"),
    ],
)
def test_the_check_catches_a_broken_algorithm(cls, broken):
    with pytest.raises(AssertionError, match=broken):
        check_algorithm(cls)
