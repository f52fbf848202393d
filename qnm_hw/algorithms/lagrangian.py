"""Lagrangian cost-shaped baselines: ``qmix-lag`` and ``mappo-lag``.

The hybrid sees the safety cost through its Lagrangian; the plain baselines treat the cost as a
metric only. These two give QMIX and MAPPO the same channel, after the practice of safe MARL
benchmarks (SafePO's MAPPO-L and the MACPO/MAPPO-L paper, Gu et al. 2023, "Safe multi-agent
reinforcement learning for multi-robot control", AIJ; PPO-Lagrangian, Ray et al. 2019): the
learner is trained on the shaped reward

    r' = r - lambda c

and after every episode the multiplier takes one dual-ascent step on the episode's cost per
agent against its budget ``delta * T`` (the ``[safety]`` table: ``delta``, ``lagrange_lr``,
``lagrange_max``; the same settings and the same update as the hybrid's, so the comparison
gives every row the same constraint)::

    lambda <- clip(lambda + lagrange_lr * (J_c / (n T) - delta) * T, 0, lagrange_max)

Differences from SafePO, stated: MAPPO-L there learns a separate cost critic and mixes the two
advantages, ``(A_r - lambda A_c) / (1 + lambda)``; here one critic learns the shaped return
(the reward-shaping form of the same Lagrangian, as in Ray et al.'s PPO-Lagrangian), so the
learner's settings model and defaults stay exactly those of the unmodified baseline (its own
table, ``[algorithms.qmix-lag]`` / ``[algorithms.mappo-lag]``, takes the same keys), and the only
difference between ``qmix`` and ``qmix-lag`` is the cost channel.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from qnm_hw.algorithms.base import EnvSpec, Transition
from qnm_hw.algorithms.mappo import MAPPO
from qnm_hw.algorithms.qmix import QMIX
from qnm_hw.core.checkpoint import Checkpoint


class CostLagrangian:
    """The multiplier of ``r - lambda c`` and its per-episode dual ascent.

    Args:
        safety: The run's ``[safety]`` table (``delta``, ``lagrange_lr``, ``lagrange_max``).
        n_agents: Agents (the budget is per agent).
    """

    def __init__(self, safety: Any, n_agents: int) -> None:
        self.delta, self.lr, self.max = safety.delta, safety.lagrange_lr, safety.lagrange_max
        self.n = n_agents
        self.value = 0.0
        self._cost = 0.0
        self._agent_steps = 0

    def shape(self, tr: Transition, *, count: bool = True) -> Transition:
        """The transition with ``rewards - lambda * costs``.

        The episode's cost is counted unless ``count`` is False (a shield's vetoed proposal:
        its step was counted already).
        """
        if count:
            self._cost += float(np.asarray(tr.costs)[tr.alive].sum())
            self._agent_steps += int(np.count_nonzero(tr.alive))
        shaped = np.asarray(tr.rewards, dtype=np.float64) - self.value * np.asarray(tr.costs)
        return dataclasses.replace(tr, rewards=shaped)

    def end_episode(self) -> float:
        """One dual-ascent step on the finished episode's cost; returns the new multiplier."""
        if self._agent_steps:
            rate = self._cost / self._agent_steps
            excess = (rate - self.delta) * (self._agent_steps / self.n)
            self.value = float(np.clip(self.value + self.lr * excess, 0.0, self.max))
        self._cost, self._agent_steps = 0.0, 0
        return self.value

    def state_dict(self) -> dict[str, float]:
        """The multiplier (checkpoints are taken between episodes: no partial episode)."""
        return {"lambda": self.value}

    def load_state_dict(self, state: dict[str, float]) -> None:
        """Inverse of :meth:`state_dict`."""
        self.value = float(state["lambda"])
        self._cost, self._agent_steps = 0.0, 0


class LagrangianShaped:
    """Mixin: the learner it precedes in the bases sees r - lambda * c, and lambda ascends.

    Written once for every cost-shaped baseline: ``class QMIXLag(LagrangianShaped, QMIX)``
    keeps QMIX's settings model, networks and update, and adds only the shaping, the dual step
    after each episode and the multiplier in the checkpoint.
    """

    def __init__(self, config: Any, spec: EnvSpec) -> None:
        super().__init__(config, spec)
        self.lagrangian = CostLagrangian(config.safety, spec.n_agents)

    def observe(self, tr: Transition) -> dict[str, float]:
        """Hand the shaped step to the learner."""
        return super().observe(self.lagrangian.shape(tr))

    def observe_vetoed(self, tr: Transition, vetoed: np.ndarray) -> dict[str, float]:
        """The penalised proposal, shaped like its executed step (its cost not counted twice)."""
        return super().observe_vetoed(self.lagrangian.shape(tr, count=False), vetoed)

    def end_episode(self, episode_metrics: dict[str, float]) -> dict[str, float]:
        """The learner's end of episode, then the multiplier's dual step."""
        out = super().end_episode(episode_metrics)
        return {**out, "lagrange": self.lagrangian.end_episode()}

    def checkpoint(self) -> Checkpoint:
        """The learner's checkpoint and the multiplier."""
        ckpt = super().checkpoint()
        ckpt.state["lagrangian"] = self.lagrangian.state_dict()
        return ckpt

    def restore(self, ckpt: Checkpoint) -> None:
        """Inverse of :meth:`checkpoint`."""
        super().restore(ckpt)
        self.lagrangian.load_state_dict(ckpt.state["lagrangian"])


class QMIXLag(LagrangianShaped, QMIX):
    """QMIX trained on the Lagrangian cost-shaped reward (QMIX's settings model)."""

    name = "qmix-lag"


class MAPPOLag(LagrangianShaped, MAPPO):
    """MAPPO trained on the Lagrangian cost-shaped reward (MAPPO's settings model)."""

    name = "mappo-lag"
