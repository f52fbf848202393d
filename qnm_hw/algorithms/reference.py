"""Reference rows for every comparison: a uniform-random policy and the rule-based prior."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from qnm_hw.algorithms.base import ActResult, Algorithm, DifferentiablePolicy, EnvSpec
from qnm_hw.core.checkpoint import Checkpoint
from qnm_hw.safety import prior


class RandomPolicy(Algorithm):
    """Uniformly random actions; the floor every learner must beat."""

    name = "random"
    learns = False

    def __init__(self, config: Any, spec: EnvSpec) -> None:
        super().__init__(config, spec)
        self.rng = np.random.default_rng(config.seed)

    def act(self, obs: np.ndarray, *, explore: bool) -> ActResult:
        """Draw one uniform action per agent."""
        n, k = len(obs), self.spec.n_actions
        return ActResult(
            actions=self.rng.integers(0, k, size=n).astype(np.int64),
            action_probs=np.full((n, k), 1.0 / k),
        )

    def checkpoint(self) -> Checkpoint:
        """The RNG state, so a resumed run draws the same actions."""
        return Checkpoint(state={"rng": self.rng.bit_generator.state})

    def restore(self, ckpt: Checkpoint) -> None:
        """Restore the RNG state."""
        self.rng.bit_generator.state = ckpt.state["rng"]


class PriorPolicy(Algorithm, DifferentiablePolicy):
    """The interpretable potential-field prior (:mod:`qnm_hw.safety.prior`) as a policy.

    Its scores are the potential field's (a rule with thresholds: no gradient), so an
    observation attack on it is black-box.
    """

    name = "prior"
    learns = False
    has_gradients = False

    def action_scores(self, obs: torch.Tensor) -> torch.Tensor:
        """The potential-field scores (the action is their argmax, save the right-of-way lot)."""
        flat = obs.detach().reshape(-1, obs.shape[-1]).numpy()
        scores = torch.from_numpy(prior.action_scores(flat).astype(np.float32))
        return scores.reshape(*obs.shape[:-1], scores.shape[-1])

    def act(self, obs: np.ndarray, *, explore: bool) -> ActResult:
        """The prior's deterministic action for each agent."""
        return ActResult(
            actions=prior.prior_actions(obs), action_probs=prior.action_distribution(obs)
        )
