"""The one algorithm interface every learner implements (hybrid CTDE and the baselines).

The episode loop in :mod:`qnm_hw.runs.driver` drives an :class:`Algorithm` the same way for all of
them: ``begin_episode`` -> (``act`` -> env step -> ``observe``)* -> ``end_episode``.
Decentralised execution: :meth:`Algorithm.act` sees only each agent's own observation.
Centralised training: :meth:`Algorithm.observe` gets the global state too.

Implementations are published under the entry-point group ``qnm_hw.algorithms`` (see
``pyproject.toml``), like backends, so no list is kept by hand.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from qnm_hw.core.checkpoint import Checkpoint
from qnm_hw.core.config import RunConfig, Section
from qnm_hw.core.registry import validate_model
from qnm_hw.safety.shield import Shield

if TYPE_CHECKING:  # annotations only: base is imported by algorithms without torch
    import torch

    from qnm_hw.core.lockstep import Member
    from qnm_hw.core.registry import Backend

ENTRY_POINT_GROUP = "qnm_hw.algorithms"
#: ``NAME+shield`` is the registered algorithm NAME wearing the shield
#: (:mod:`qnm_hw.algorithms.shielded`): every algorithm has one, none is registered by hand.
SHIELD_SUFFIX = "+shield"


@dataclass(frozen=True)
class EnvSpec:
    """What an algorithm needs to know about the environment.

    ``sensor_radius``, ``v_max`` and ``v_safe`` are the forest's sensing and velocity limits
    (what the hybrid's shield needs to read distances and speeds off an observation).
    """

    n_agents: int
    obs_dim: int
    state_dim: int
    n_actions: int
    agents: tuple[str, ...]
    sensor_radius: int = 3
    v_max: int = 3
    v_safe: int = 1

    def shield(self) -> Shield:
        """The shield of this environment (:class:`qnm_hw.safety.shield.Shield`)."""
        return Shield(self.sensor_radius, self.v_max, self.v_safe)


@dataclass
class Transition:
    """One environment step for all agents (arrays have the agents on axis 0).

    Attributes:
        obs: Observations before the step [n, obs_dim].
        state: Global state before the step [state_dim] (centralised training only).
        actions: Actions taken [n].
        rewards: Rewards [n].
        costs: Safety costs [n] (1.0 on a violation).
        next_obs: Observations after the step [n, obs_dim].
        next_state: Global state after the step.
        terminated: Agent ended (crash) [n] bool.
        truncated: Episode cut at max_cycles [n] bool.
        alive: Agents that acted this step [n] bool.
    """

    obs: NDArray[Any]
    state: NDArray[Any]
    actions: NDArray[Any]
    rewards: NDArray[Any]
    costs: NDArray[Any]
    next_obs: NDArray[Any]
    next_state: NDArray[Any]
    terminated: NDArray[Any]
    truncated: NDArray[Any]
    alive: NDArray[Any]


@dataclass
class ActResult:
    """Actions for all agents plus what the decision trace records.

    Attributes:
        actions: Chosen actions [n] (int64).
        action_probs: The policy's action distribution [n, n_actions] (for entropy/diversity).
        trace: Per-agent arrays for the decision trace (z distribution, spike counts, which
            safety layer intervened...), each with the agents on axis 0.
        counters: Per-step counts to sum over the episode (interventions, shots, failovers).
        timings: Per-module wall latency of this decision in milliseconds.
        gauges: Per-step values averaged over the episode (KL, spike entropy, energy...).
    """

    actions: NDArray[Any]
    action_probs: NDArray[Any]
    trace: dict[str, NDArray[Any]] = field(default_factory=dict)
    counters: dict[str, float] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    gauges: dict[str, float] = field(default_factory=dict)


class NoSettings(Section):
    """An algorithm with no settings of its own (it reads only the shared sections)."""


class Algorithm(abc.ABC):
    """A MARL learner. Subclasses are readable top to bottom, one file each.

    Each declares its own settings as a :class:`~qnm_hw.core.config.Section` model next to its
    code (``Config``; unknown keys are errors), read from ``[algorithms.NAME]`` of the run
    config into ``self.hp``; the shared sections (``[train]``, ``[neuro]``...) stay on
    ``self.config``.
    """

    name: ClassVar[str]
    #: This algorithm's settings model (``[algorithms.NAME]``).
    Config: ClassVar[type[Section]] = NoSettings
    #: Its random stream: :meth:`stream_seed` mixes it with the master seed, so the learner's
    #: draws are independent of the environment's episode streams (which use 0 and 1).
    seed_stream: ClassVar[int] = 2
    #: Whether the algorithm learns (False for the reference rows random and prior).
    learns: ClassVar[bool] = True
    #: Backend kinds whose configured profiles the run checks before it starts.
    backend_kinds: ClassVar[tuple[str, ...]] = ()
    #: It wears the shield itself (the hybrid, ``[safety] shield``): no ``NAME+shield`` row.
    shields_itself: ClassVar[bool] = False

    def __init__(self, config: RunConfig, spec: EnvSpec) -> None:
        self.config = config
        self.spec = spec
        self.hp = self.settings(config)

    def stream_seed(self) -> int:
        """This algorithm's seed: the master seed and :attr:`seed_stream` through SeedSequence."""
        return self.seed_for(self.config.seed, self.seed_stream)

    @staticmethod
    def seed_for(master: int, stream: int) -> int:
        """The seed of stream ``stream`` of master seed ``master`` (through SeedSequence)."""
        return int(np.random.SeedSequence([master, stream]).generate_state(1)[0])

    @classmethod
    def table(cls) -> str:
        """The name of its ``[algorithms.NAME]`` table: its own (a shielded row: its learner's)."""
        return cls.name

    @classmethod
    def settings(cls, config: RunConfig) -> Any:
        """This algorithm's validated ``[algorithms.NAME]`` table (raises ConfigError)."""
        name = cls.table()
        return validate_model(cls.Config, config.algorithms.get(name, {}), f"[algorithms.{name}]")

    @classmethod
    def notes(cls, config: RunConfig) -> list[str]:
        """What a user should know before a run of ``config`` starts (one line each).

        Printed by the command line before training; e.g. a setting that makes the run
        learn nothing. None by default.
        """
        return []

    @classmethod
    def demonstration_episodes(cls, config: RunConfig) -> int:
        """How many first training episodes of ``config`` a demonstrator acts, not the policy.

        The report shades them on its training curves. None by default.
        """
        return 0

    def begin_episode(  # noqa: B027
        self, obs: NDArray[Any], *, explore: bool, episode: int, record: bool = False
    ) -> None:
        """Called after ``reset``.

        Args:
            obs: First observations.
            explore: False in evaluation.
            episode: Episode index.
            record: The detailed trace (e.g. spike rasters) is wanted.
        """

    @abc.abstractmethod
    def act(self, obs: NDArray[Any], *, explore: bool) -> ActResult:
        """Choose actions for all agents from their own observations only."""

    def observe(self, transition: Transition) -> dict[str, float]:
        """Learn from one step (training only); returns losses to log."""
        return {}

    def on_shielded(self, executed: NDArray[Any], vetoed: NDArray[Any]) -> None:  # noqa: B027
        """A shield replaced the last :meth:`act`'s proposals where ``vetoed`` by ``executed``.

        Called at decision time, before the environment steps, whenever a shield vetoed some
        proposal; an on-policy learner records the executed actions' log-probabilities here
        (the environment executes ``executed``, and :meth:`observe` gets it).
        """

    def observe_vetoed(self, transition: Transition, vetoed: NDArray[Any]) -> dict[str, float]:
        """Learn from the shield-vetoed proposals of the step :meth:`observe` just got.

        Shield-aware learning (Alshiekh et al. 2018; ElSayed-Aly et al. 2021 for MARL): the
        environment executed the shield's actions; ``transition`` is that step with the vetoed
        agents' proposals in ``actions`` and the reward less ``[safety] shield_penalty`` where
        ``vetoed`` (everything else as observed), so the learner learns that the proposal is
        punished instead of never seeing it. The default learns nothing (reference rows).
        """
        return {}

    def end_episode(self, episode_metrics: dict[str, float]) -> dict[str, float]:
        """Episode-level learning (e.g. the quantum planner, the Lagrange multiplier)."""
        return {}

    def explain(self, trace: dict[str, NDArray[Any]]) -> dict[str, Any] | None:
        """An explanation of a recorded episode (the hybrid's causal graph), if any."""
        return None

    def checkpoint(self) -> Checkpoint:
        """Everything needed to continue exactly (weights, optimiser, RNG, replay...)."""
        return Checkpoint()

    def restore(self, ckpt: Checkpoint) -> None:  # noqa: B027
        """Inverse of :meth:`checkpoint`."""

    def close(self) -> None:  # noqa: B027
        """Release simulators and backends."""

    def backends(self) -> dict[str, Backend]:
        """The hardware backends this algorithm executes on, by kind (none by default).

        What a run's ``provenance.json`` describes (each one's calibration record;
        :func:`qnm_hw.runs.hardware.hardware_provenance`). An algorithm that builds a backend
        returns it here, under ``quantum`` or ``neuromorphic``.
        """
        return {}

    def hardware_notes(self) -> dict[str, dict[str, Any]]:
        """What the algorithm chose on its backends, by kind, for the run's provenance.

        E.g. the hybrid's quantum entry: what ``mitigation = "auto"`` resolved to and the
        planner's layout. None by default.
        """
        return {}

    def decision_scores(self) -> DifferentiablePolicy | None:
        """What decides this algorithm's evaluation actions, as a :class:`DifferentiablePolicy`.

        ``self`` where the algorithm declares it, else None; an algorithm whose decision lives
        in a policy object (the hybrid's) returns that object. :func:`scored` asks here.
        """
        return self if isinstance(self, DifferentiablePolicy) else None


class Policy(abc.ABC):
    """A trained policy that acts without its learner (no replay, optimiser or schedule).

    What evaluation, export and porting need of a policy: greedy decisions for all agents from
    their own observations (:func:`qnm_hw.runs.driver.run_policy_episode` drives it). The
    hybrid's is :class:`qnm_hw.hybrid.policy.HybridPolicy`.

    Attributes:
        n_actions: Actions per agent.
    """

    n_actions: int

    @abc.abstractmethod
    def reset(self, *, record: bool = False) -> None:
        """Start an episode (``record``: keep what a decision trace records)."""

    @abc.abstractmethod
    def act(self, obs: NDArray[Any]) -> ActResult:
        """Greedy actions for all agents from their own observations ``[n, obs_dim]``."""


class DifferentiablePolicy(abc.ABC):
    """A policy whose evaluation decision is the argmax of per-action scores of its observation.

    The contract: in evaluation (``act(obs, explore=False)``) each agent's action is the argmax
    of its row of :meth:`action_scores` (ties: the lowest index), save a rule the algorithm
    documents on top of it (the prior's right-of-way lot, a shield); so the policy is
    deterministic in evaluation, and an observation attack can aim at exactly that decision.
    The robustness evaluation (:mod:`qnm_hw.evaluation.robustness`) attacks it through these
    scores: by gradient (FGSM/PGD) where :attr:`has_gradients`, else by a black-box search of
    the same L-infinity budget, and reads its Policy Deviation as the rate of changed decisions.

    An algorithm declares it by inheriting it; :func:`scored` is where the robustness
    evaluation asks for it. A policy that holds its decision apart from its learner declares
    it on the policy object, and the learner's :meth:`Algorithm.decision_scores` returns that
    object (the hybrid's :class:`~qnm_hw.hybrid.policy.HybridPolicy`).

    Attributes:
        has_gradients: The scores are differentiable in the observation (autograd through a
            dense network; a spiking network through its surrogate gradient). False: they
            are not (a rule-based policy), and attacks are black-box.
    """

    has_gradients: ClassVar[bool] = True

    @abc.abstractmethod
    def action_scores(self, obs: torch.Tensor) -> torch.Tensor:
        """Scores ``[..., n_agents, n_actions]`` of observations ``[..., n_agents, obs_dim]``.

        Logits or Q-values, higher preferred; float32, differentiable in ``obs`` when
        :attr:`has_gradients`. Leading batch dimensions are candidates of the same agents.
        No side effects: no random draw, no state of the policy changes.
        """


class SeedBatched(abc.ABC):
    """An algorithm whose learning updates can be taken together with other seeds' of its row.

    ``qnm-hw compare --seed-batch S`` trains S seeds of such a row in one process, each seed's
    run through the same code as alone (:func:`qnm_hw.runs.driver.train`), in lockstep
    (:mod:`qnm_hw.core.lockstep`); each seed's learner joins the batch and routes its costly
    step through :meth:`Member.call <qnm_hw.core.lockstep.Member.call>`. The contract: every
    seed's results (losses, weights, optimiser state, generator states) are bit for bit those
    of the same seed trained alone, whoever else is in the batch.
    """

    @abc.abstractmethod
    def join_seed_batch(self, member: Member) -> None:
        """From now on, take the learning updates together with ``member``'s other seeds."""


def scored(algo: Algorithm) -> DifferentiablePolicy | None:
    """``algo``'s :class:`DifferentiablePolicy`, or None where it declares none."""
    return algo.decision_scores()
