"""The hybrid's own settings: its keys of ``[quantum]``, ``[neuro]``, ``[safety]``; its ablations.

The run config (:class:`qnm_hw.core.config.RunConfig`) is defined in the bottom layer, so every
layer reads it; each of these three tables is shared there by the keys other algorithms read
too (:class:`~qnm_hw.core.config.QuantumSection`: the backend every run names;
:class:`~qnm_hw.core.config.NeuroSection`: the spiking network that ``vdn-snn`` and ``vdn-dqn``
build the same way; :class:`~qnm_hw.core.config.SafetySection`: the constraint, the Lagrange
multiplier's step and clamp the ``*-lag`` baselines use, and the shield). The models here add the
keys only the hybrid reads, and are what a run config validates its tables with: qnm-hw
registers them in the entry-point group ``qnm_hw.config_sections``
(:func:`qnm_hw.core.config.section_model`). Each keeps its table's key order
(``key_order``), so a config file reads as before the split.

Also the hybrid's ablations (:data:`ABLATIONS`, ``--ablate``), the ones that apply to a trained
policy (:data:`DECISION_ABLATIONS`) and the settings that switch its safety layers off
(:data:`SAFETY_OFF`, ``qnm-hw evaluate --no-safety``).

Imports only :mod:`qnm_hw.core` (pydantic, no torch or Qiskit), so the run config can load it.
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal, TypeVar

import pydantic
from pydantic import Field

from qnm_hw.core.config import (
    NeuroSection,
    PosInt,
    Prob,
    QuantumSection,
    RunConfig,
    SafetySection,
    SharedSection,
    merge_tables,
)
from qnm_hw.core.errors import ConfigError


class QuantumConfig(QuantumSection):
    """The quantum latent planner, and how its circuits run on the ``[quantum]`` backend.

    Attributes:
        planner: ``qaoa`` (the paper's QAOA latent planner) or ``vqc`` (data re-uploading VQC).
        n_qubits: Qubits per agent; 6 gives 64 latent plans.
        depth: QAOA depth p.
        shots: Shots per circuit execution.
        lr: Parameter-shift learning rate.
        temporal_penalty: Weight of ||theta_t - theta_{t-1}||^2.
        mitigation: Techniques stacked (``readout`` or ``m3``, then ``zne``), or ``auto`` to use
            the calibration record's recommendation for this shot budget.
        calibration: A calibration record applied to the quantum backend (before the user's
            own record of the profile, which comes before the profile's ``calibration``:
            :func:`qnm_hw.hardware.records.choose_record`; ``--calibration FILE``, made absolute
            from the working directory). A relative path in a config file is looked up next to
            the profile, then in the shipped records.
        replan_every: Hold a plan for k steps (temporal abstraction for hybrid latency).
        amplitude_masking: Give infeasible plans zero probability.
        gradient_on: Where the planner's parameter-shift circuits run: ``exact`` (the batched
            statevector engine, exact and cheap) or ``backend`` (all shifted circuits of all
            agents in one call on the configured quantum backend).
        plans: Where plans come from: ``circuit`` (the QAOA/VQC planner, sampled on the
            backend), or the ablations ``classical`` (the exact classical optimiser of the cost
            the circuit encodes: brute force over the 64 plans, no circuit), ``prior`` (the
            argmax of the rule-based plan prior, what ``classical`` was before issue 33) and
            ``uniform`` (uniform over the feasible plans).
        observation: What the two modules read: ``full`` (both the whole observation) or
            ``split`` (the planner's costs the mission fields, the spiking network the reactive
            fields and the plan; feasibility stays on the whole observation; the lists and
            why: :mod:`qnm_hw.hybrid.split`).
    """

    key_order: ClassVar[tuple[str, ...]] = (
        "backend",
        "planner",
        "n_qubits",
        "depth",
        "shots",
        "lr",
        "temporal_penalty",
        "mitigation",
        "calibration",
        "replan_every",
        "amplitude_masking",
        "gradient_on",
        "plans",
        "observation",
    )

    planner: Literal["qaoa", "vqc"] = "qaoa"
    n_qubits: Literal[6] = 6
    depth: Annotated[int, Field(ge=1, le=10)] = 2
    shots: Annotated[int, Field(ge=1, le=1_000_000)] = 500
    lr: Annotated[float, Field(gt=0.0, le=10.0)] = 0.01
    temporal_penalty: Annotated[float, Field(ge=0.0, le=100.0)] = 0.1
    mitigation: list[Literal["readout", "m3", "zne"]] | Literal["auto"] = Field(
        default_factory=list
    )
    calibration: str | None = None
    replan_every: Annotated[int, Field(ge=1, le=1000)] = 5
    amplitude_masking: bool = True
    gradient_on: Literal["exact", "backend"] = "exact"
    plans: Literal["circuit", "classical", "prior", "uniform"] = "circuit"
    observation: Literal["full", "split"] = "full"

    @pydantic.field_validator("mitigation")
    @classmethod
    def _stackable(cls, value: Any) -> Any:
        # The stack rule of qnm_hw.hardware.mitigation.Stack (checked here, before a run
        # starts, without importing the hardware layer): one corrector, at most one ZNE.
        if value != "auto":
            if len(set(value)) != len(value):
                raise ValueError(f"mitigation {value} names a technique twice")
            if {"readout", "m3"} <= set(value):
                raise ValueError("mitigation stacks one readout corrector: readout or m3")
        return value


class NeuroConfig(NeuroSection):
    """The hybrid's spiking-DQN learner, beside the network of the shared ``[neuro]`` keys.

    Attributes:
        lr: Adam learning rate.
        target_update_every: Learner updates between target-network syncs.
        replay_size: Replay buffer capacity (transitions).
        guard: Build the inhibitory safety guard into the network.
        demo_episodes: The hybrid's first training episodes in which the rule-based prior acts
            and its transitions become demonstrations (DQfD, Hester et al. 2018).
        pretrain_updates: Updates on the demonstrations alone after the last demo episode.
        demo_margin: DQfD large-margin loss margin, in Q units.
        demo_weight: Weight of the large-margin loss.
        demo_ratio: Share of each later minibatch drawn from the demonstrations.
        demo_epsilon: Exploration rate right after the warm start (decays to epsilon_end);
            a warm-started network explores from there, not from epsilon_start.
        count_margin: Spike-count margin the network's greedy action should win by on every
            replay row (a hinge beside the TD loss; 0 = off). It keeps the decisions apart by
            more spikes than a chip with other dynamics changes (the Loihi emulator; README
            "Porting a trained policy").
        count_margin_weight: Weight of that hinge, per spike short of the margin.
    """

    key_order: ClassVar[tuple[str, ...]] = (
        "backend",
        "n_hidden",
        "tau_rc",
        "tau_ref",
        "tau_syn",
        "threshold",
        "dt",
        "steps_per_decision",
        "lr",
        "spike_energy_beta",
        "surrogate_alpha",
        "target_update_every",
        "replay_size",
        "guard",
        "population",
        "dueling",
        "advantage_scale",
        "demo_episodes",
        "pretrain_updates",
        "demo_margin",
        "demo_weight",
        "demo_ratio",
        "demo_epsilon",
        "count_margin",
        "count_margin_weight",
    )

    lr: Annotated[float, Field(gt=0.0, le=10.0)] = 1e-3
    target_update_every: PosInt = 200
    replay_size: PosInt = 50_000
    guard: bool = True
    demo_episodes: Annotated[int, Field(ge=0, le=100_000)] = 0
    pretrain_updates: Annotated[int, Field(ge=0, le=10_000_000)] = 0
    demo_margin: Annotated[float, Field(ge=0.0, le=1000.0)] = 0.8
    demo_weight: Annotated[float, Field(ge=0.0, le=1000.0)] = 1.0
    demo_ratio: Prob = 0.25
    demo_epsilon: Prob = 0.2
    count_margin: Annotated[float, Field(ge=0.0, le=1000.0)] = 0.0
    count_margin_weight: Annotated[float, Field(ge=0.0, le=1000.0)] = 0.1


class SafetyConfig(SafetySection):
    """The hybrid's layered safety mechanisms (each switchable), beside the shared constraint.

    Attributes:
        kl_weight: Weight lambda of KL(pi_quantum || pi_prior).
        lagrangian: Drive the violation rate below delta with a Lagrange multiplier.
        spiking_guard: Inhibitory spiking guard active at execution.
        fusion: The quantum plan and the prior settle the spiking network's ties; a silent
            network fails over to the prior.
        flat_plan_alpha: An agent's plan distribution counts as flat (decohered), and the agent
            fails over to the prior's plan, when the G-test's p-value that its shots came from
            a uniform draw over the feasible plans exceeds this.
        failover_margin: The spiking decision is irregular, and the agent fails over to the
            prior, when its smoothed top-two action spike counts differ by at most this many
            spikes (0: only a silent output layer or an exact tie, a network that did not
            decide).
        retries: Backend retries before failover.
        timeout_s: Backend call timeout (for a quantum backend, the floor of a timeout that
            scales with its measured job time: :mod:`qnm_hw.hardware.quantum.timing`).
        smoothing: Spike-rate moving-average window for action smoothing (1 = off).
    """

    key_order: ClassVar[tuple[str, ...]] = (
        "delta",
        "kl_weight",
        "lagrangian",
        "lagrange_lr",
        "lagrange_max",
        "spiking_guard",
        "fusion",
        "shield",
        "shield_penalty",
        "flat_plan_alpha",
        "failover_margin",
        "retries",
        "timeout_s",
        "smoothing",
    )

    kl_weight: Annotated[float, Field(ge=0.0, le=100.0)] = 0.1
    lagrangian: bool = True
    spiking_guard: bool = True
    fusion: bool = True
    flat_plan_alpha: Prob = 0.01
    failover_margin: Annotated[float, Field(ge=0.0, le=1000.0)] = 0.0
    retries: Annotated[int, Field(ge=0, le=20)] = 2
    timeout_s: Annotated[float, Field(gt=0.0, le=3600.0)] = 30.0
    smoothing: Annotated[int, Field(ge=1, le=100)] = 3


_Table = TypeVar("_Table", bound=SharedSection)


def _as(table: SharedSection, model: type[_Table]) -> _Table:
    if not isinstance(table, model):
        raise TypeError(
            f"[{model.table}] holds a {type(table).__name__}, not the hybrid's {model.__name__} "
            "(another model is registered in qnm_hw.config_sections)"
        )
    return table


def quantum_of(config: RunConfig) -> QuantumConfig:
    """``config``'s ``[quantum]`` as the hybrid's model, which the run config validated it with."""
    return _as(config.quantum, QuantumConfig)


def neuro_of(config: RunConfig) -> NeuroConfig:
    """``config``'s ``[neuro]`` as the hybrid's model."""
    return _as(config.neuro, NeuroConfig)


def safety_of(config: RunConfig) -> SafetyConfig:
    """``config``'s ``[safety]`` as the hybrid's model."""
    return _as(config.safety, SafetyConfig)


#: ``--ablate NAME``: the config change that removes one module of the hybrid (run and compare).
ABLATIONS: dict[str, dict[str, Any]] = {
    "fusion": {"safety": {"fusion": False}},
    "planner": {"quantum": {"plans": "classical"}},
    "prior-plans": {"quantum": {"plans": "prior"}},
    "uniform-plans": {"quantum": {"plans": "uniform"}},
    "guard": {"safety": {"spiking_guard": False}},
    "lagrangian": {"safety": {"lagrangian": False}},
    "shield": {"safety": {"shield": False}},
    # The controls of issue 33's protocol: what the KL regulariser and the demonstrations buy.
    "kl": {"safety": {"kl_weight": 0.0}},
    "demos": {"neuro": {"demo_episodes": 0}},
    # Not a removal: the observation split of issue 33 item 4 (hybrid~split, and with a plan
    # ablation hybrid~split+planner, hybrid~split+uniform-plans).
    "split": {"quantum": {"observation": "split"}},
}


#: The ablations that remove a decision-time layer of the hybrid without changing what it
#: learnt, so a trained checkpoint can be evaluated without them (``robustness --ablate``).
DECISION_ABLATIONS: tuple[str, ...] = (
    "fusion",
    "shield",
    "guard",
    "planner",
    "prior-plans",
    "uniform-plans",
)


def check_decision_ablations(names: list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """``names`` if each is a :data:`DECISION_ABLATIONS` entry (in order, once each).

    Raises:
        ConfigError: another name (a training-time ablation names its ``hybrid~NAME`` row).
    """
    for name in names:
        if name in ABLATIONS and name not in DECISION_ABLATIONS:
            raise ConfigError(
                f"ablation {name!r} changes what is trained, not only how a trained policy "
                f"decides; train the hybrid~{name} row instead, or evaluate without it "
                f"(evaluation-time ablations: {', '.join(DECISION_ABLATIONS)})"
            )
        if name not in DECISION_ABLATIONS:
            raise ConfigError(
                f"unknown ablation {name!r}; evaluation-time ablations: "
                f"{', '.join(DECISION_ABLATIONS)}"
            )
    return tuple(dict.fromkeys(names))


def ablation_overrides(
    names: list[str] | tuple[str, ...], onto: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The config table that applies the named ablations (:data:`ABLATIONS`).

    Args:
        names: Ablation names.
        onto: A config table to apply them on top of (not modified).

    Raises:
        ConfigError: an unknown name (the message lists the known ones).
    """
    out: dict[str, Any] = dict(onto or {})
    for name in names:
        if name not in ABLATIONS:
            raise ConfigError(f"unknown ablation {name!r}; choose from {', '.join(ABLATIONS)}")
        out = merge_tables(out, ABLATIONS[name])
    return out


#: ``qnm-hw evaluate --no-safety``: every safety layer of the hybrid off (amplitude masking, the
#: spiking guard, fusion, smoothing, the shield; the Lagrangian is a training-time layer).
SAFETY_OFF: dict[str, dict[str, Any]] = {
    "quantum": {"amplitude_masking": False},
    "safety": {"spiking_guard": False, "fusion": False, "smoothing": 1, "shield": False},
}
