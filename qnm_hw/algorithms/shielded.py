"""``ALGO+shield``: any registered algorithm wearing the shield, in training and in evaluation.

The shield is the hybrid's (:mod:`qnm_hw.safety.shield`): the learner proposes, every proposal
the agent's own observation shows unsafe is replaced by the best-ranked safe action (ranked by
the learner's Q-values where its decision trace has them, else by its action distribution;
ties: the lowest index, hover first), and the environment executes the shield's choice. So the
comparison can give every row the safety layer that the hybrid wears, and say what the shield
buys each of them (issue 33: the shield, not the hybrid's learning, kept its violations low).

Shield-aware learning, as the shielding literature does it (Alshiekh et al. 2018, "Safe
Reinforcement Learning via Shielding", AAAI; ElSayed-Aly et al. 2021, "Safe Multi-Agent
Reinforcement Learning via Shielding", AAMAS): the learner observes the executed step as usual,
and then, where the shield vetoed, the same step with the proposal as the action and the reward
less ``[safety] shield_penalty`` (:meth:`~qnm_hw.algorithms.base.Algorithm.observe_vetoed`),
the transition the hybrid stores for its own vetoes. What a learner makes of it is its own:
replay learners store it beside the executed step; MAPPO records the executed action's
log-probability under its policy (:meth:`~qnm_hw.algorithms.base.Algorithm.on_shielded`) and
adds the penalised proposal to its PPO batch.

The row reads its learner's settings (``[algorithms.mappo]`` for ``mappo+shield``) and the
``[safety]`` table; a ``[algorithms."mappo+shield"]`` table is refused. Every decision records
``shielded = 1`` (gauge), ``decided_shield`` (the share of agents the shield overrode) and the
``shield_interventions`` counter, so a run's metrics and evaluations say the row was shielded.
The hybrid shields itself (``[safety] shield``) and has no ``+shield`` row.
"""

from __future__ import annotations

import dataclasses
from functools import cache
from typing import Any, ClassVar

import numpy as np

from qnm_hw.algorithms.base import (
    SHIELD_SUFFIX,
    ActResult,
    Algorithm,
    DifferentiablePolicy,
    EnvSpec,
    Transition,
)
from qnm_hw.core.checkpoint import Checkpoint
from qnm_hw.core.config import RunConfig
from qnm_hw.core.errors import ConfigError
from qnm_hw.core.registry import Backend


class Shielded(Algorithm):
    """A learner behind the shield (subclassed per learner by :func:`shielded_class`)."""

    learner: ClassVar[type[Algorithm]]

    def __init__(self, config: Any, spec: EnvSpec) -> None:
        self.inner = self.learner(config, spec)
        super().__init__(config, spec)
        self.shield = spec.shield()
        self.penalty = float(config.safety.shield_penalty)
        self._proposed = np.zeros(spec.n_agents, dtype=np.int64)
        self._vetoed = np.zeros(spec.n_agents, dtype=bool)

    @classmethod
    def table(cls) -> str:
        """The learner's table: ``mappo+shield`` is configured as ``[algorithms.mappo]``."""
        return cls.learner.table()

    @classmethod
    def settings(cls, config: RunConfig) -> Any:
        """The learner's settings; a table under the shielded name is an error that says so."""
        if cls.name in config.algorithms:
            raise ConfigError(
                f'[algorithms."{cls.name}"]: a shielded row reads its learner\'s settings; '
                f"move the keys to [algorithms.{cls.table()}] (the shield's own is "
                "[safety] shield_penalty)"
            )
        return cls.learner.settings(config)

    # -- execution: the learner proposes, the shield disposes ---------------------------------
    def begin_episode(
        self, obs: np.ndarray, *, explore: bool, episode: int, record: bool = False
    ) -> None:
        """The learner's start of episode."""
        self.inner.begin_episode(obs, explore=explore, episode=episode, record=record)

    def act(self, obs: np.ndarray, *, explore: bool) -> ActResult:
        """The learner's actions with every unsafe proposal replaced by a safe one."""
        res = self.inner.act(obs, explore=explore)
        ranking = res.trace.get("q_values", res.action_probs)
        executed, vetoed = self.shield.apply(obs, res.actions, ranking)
        self._proposed, self._vetoed = np.asarray(res.actions, dtype=np.int64).copy(), vetoed
        if vetoed.any():
            self.inner.on_shielded(executed, vetoed)
            probs = np.array(res.action_probs, dtype=np.float64)
            probs[vetoed] = np.eye(probs.shape[1])[executed[vetoed]]
            res.action_probs = probs
        res.actions = executed
        before = res.counters.get("shield_interventions", 0.0)
        res.counters["shield_interventions"] = before + float(vetoed.sum())
        res.gauges.update(shielded=1.0, decided_shield=float(vetoed.mean()))
        res.trace["shield_proposed"] = self._proposed.copy()
        return res

    # -- learning: the executed step, then the penalised proposals ----------------------------
    def observe(self, tr: Transition) -> dict[str, float]:
        """The executed step to the learner, then its vetoed proposals with the penalty."""
        losses = self.inner.observe(tr)
        vetoed = self._vetoed & np.asarray(tr.alive, dtype=bool)
        if vetoed.any():
            proposal = dataclasses.replace(
                tr,
                actions=np.where(vetoed, self._proposed, tr.actions).astype(np.int64),
                rewards=np.asarray(tr.rewards, dtype=np.float64) - self.penalty * vetoed,
            )
            losses = {**losses, **self.inner.observe_vetoed(proposal, vetoed)}
        return losses

    def end_episode(self, episode_metrics: dict[str, float]) -> dict[str, float]:
        """The learner's end of episode."""
        return self.inner.end_episode(episode_metrics)

    def explain(self, trace: dict[str, np.ndarray]) -> dict[str, Any] | None:
        """The learner's explanation, if any."""
        return self.inner.explain(trace)

    def checkpoint(self) -> Checkpoint:
        """The learner's checkpoint (the shield holds no state between decisions)."""
        return self.inner.checkpoint()

    def restore(self, ckpt: Checkpoint) -> None:
        """Inverse of :meth:`checkpoint`."""
        self.inner.restore(ckpt)

    def close(self) -> None:
        """Close the learner."""
        self.inner.close()

    def backends(self) -> dict[str, Backend]:
        """The learner's backends."""
        return self.inner.backends()

    def hardware_notes(self) -> dict[str, dict[str, Any]]:
        """The learner's notes on them."""
        return self.inner.hardware_notes()


class ShieldedScores(DifferentiablePolicy):
    """A shielded learner's proposals as scores: the learner's own (the shield acts after)."""

    inner: Algorithm

    def action_scores(self, obs: Any) -> Any:
        """The learner's scores (an attack aims at its proposal; the shield then vets it)."""
        assert isinstance(self.inner, DifferentiablePolicy)
        return self.inner.action_scores(obs)


@cache
def shielded_class(learner: type[Algorithm]) -> type[Shielded]:
    """The ``NAME+shield`` class of ``learner`` (one per learner, made on first use).

    Raises:
        ConfigError: the learner shields itself (the hybrid: ``[safety] shield``).
    """
    if learner.shields_itself:
        raise ConfigError(
            f"{learner.name}{SHIELD_SUFFIX}: {learner.name} wears its own shield; switch it with "
            "[safety] shield = true/false"
        )
    attrs = {
        "name": learner.name + SHIELD_SUFFIX,
        "learner": learner,
        "Config": learner.Config,
        "seed_stream": learner.seed_stream,
        "learns": learner.learns,
        "backend_kinds": learner.backend_kinds,
        "__doc__": f"{learner.__name__} behind the shield ({__name__}).",
    }
    bases: tuple[type, ...] = (Shielded,)
    if issubclass(learner, DifferentiablePolicy):  # the shield is a rule on top of the argmax
        bases = (Shielded, ShieldedScores)
        attrs["has_gradients"] = learner.has_gradients
    return type(f"Shielded{learner.__name__}", bases, attrs)
