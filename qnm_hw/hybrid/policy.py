"""The hybrid's policy without its learner: planner parameters, a network, the safety settings.

:class:`HybridPolicy` is what a trained hybrid *is*: the QAOA planner's parameters, the spiking
network as a :class:`~qnm_hw.hardware.neuromorphic.NetworkSpec`, and the settings of the layers
that turn their outputs into an action (fusion, smoothing, failover, shield). It exists without
an environment, a replay buffer, an optimiser or a backend: :meth:`HybridPolicy.from_checkpoint`
reads it out of a training checkpoint (what ``qnm-hw export`` does), :meth:`HybridPolicy.
from_bundle` out of a bundle. :meth:`HybridPolicy.on` binds it to a quantum and a neuromorphic
backend (each built once); bound, :meth:`HybridPolicy.act` decides for all agents from their own
observations. :class:`~qnm_hw.hybrid.algorithm.HybridCTDE` owns one and adds what learning needs
(exploration, demonstrations, replay, the DQN, REINFORCE, the Lagrangian).

One decision (:meth:`HybridPolicy.propose`, then :meth:`HybridPolicy.shield`): plan every
``replan_every`` steps (the circuit, retried, failing over to the prior), run the spiking network,
smooth its counts, fuse (:func:`~qnm_hw.hybrid.fusion.fuse`), shield. The module docstring of
:mod:`qnm_hw.hybrid.algorithm` has the why of each step, with its measurements.
"""

from __future__ import annotations

import abc
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import torch
from numpy.typing import NDArray

from qnm_hw.algorithms.base import ActResult, Algorithm, DifferentiablePolicy, Policy
from qnm_hw.calibration import recommend
from qnm_hw.core.errors import UserError
from qnm_hw.env.config import ForestConfig
from qnm_hw.env.layout import N_ACTIONS
from qnm_hw.hardware import neuromorphic, quantum
from qnm_hw.hardware.mitigation import Stack, as_stack
from qnm_hw.hardware.neuromorphic import Decision, NeuromorphicBackend, Runner
from qnm_hw.hardware.neuromorphic.energy import energy_per_decision, planner_energy_j
from qnm_hw.hardware.quantum import QuantumBackend
from qnm_hw.hardware.reliability import BackendCaller, Closeable
from qnm_hw.hybrid.fusion import FAILOVER_BITS, INTERVENTION_BITS, fuse, plan_actions, who_decided
from qnm_hw.hybrid.planner import PlannerInputs, QuantumPlanner, make_planner
from qnm_hw.hybrid.plans import plan_features, plan_prior
from qnm_hw.metrics.causal import causal_graph
from qnm_hw.metrics.information import kl_divergence, uniform_fit_p
from qnm_hw.safety import prior as prior_policy
from qnm_hw.safety.shield import Shield
from qnm_hw.spiking.learner import SpikingQNetwork

if TYPE_CHECKING:
    from qnm_hw.hardware.neuromorphic.spec import NetworkSpec

#: The planner's seed stream (:meth:`qnm_hw.algorithms.base.Algorithm.stream_seed`).
PLANNER_STREAM = 11
_R = TypeVar("_R", bound=Closeable)


class PortablePolicy(abc.ABC):
    """A policy that exports as a bundle and ports to other backends.

    A spiking network executed per agent, driven by a quantum planner's latent plans. Bundle
    export and the port check use only what is declared here.

    The quantum planner whose plans the network executes is :attr:`planner`, the backend it
    samples on :attr:`qbackend`.
    """

    @property
    @abc.abstractmethod
    def planner(self) -> QuantumPlanner:
        """The quantum planner whose plans the network executes."""

    @property
    @abc.abstractmethod
    def qbackend(self) -> QuantumBackend:
        """The quantum backend the planner samples on."""

    @abc.abstractmethod
    def policy_spec(self) -> NetworkSpec:
        """The trained spiking network."""

    @abc.abstractmethod
    def load_policy(self, spec: NetworkSpec, planner_state: dict[str, Any]) -> None:
        """Execute a given policy from now on: a network and the planner's parameters."""

    @abc.abstractmethod
    def greedy_actions(
        self, obs: NDArray[Any], z: NDArray[Any], *, twin: bool = False
    ) -> NDArray[Any]:
        """Greedy motor actions for any number of (observation, plan) rows."""

    @abc.abstractmethod
    def network_inputs(self, obs: NDArray[Any], z: NDArray[Any]) -> NDArray[Any]:
        """The network's inputs for (observation, plan) rows (its fields of the observation)."""


def portable(algo: Any) -> PortablePolicy:
    """``algo`` as a :class:`PortablePolicy`, or a UserError saying it does not export."""
    if not isinstance(algo, PortablePolicy):
        raise UserError(
            f"{algo.name!r} policies do not export or port: only a PortablePolicy does "
            "(a spiking network with a quantum planner, e.g. hybrid)"
        )
    return algo


def forest_shield(config: Any) -> Shield:
    """The shield of the run config's forest, read from its settings (no world is built)."""
    forest = ForestConfig.from_kwargs(config.env.forest_kwargs())
    return Shield(forest.sensor_radius, forest.v_max, forest.v_safe)


def build_planner(config: Any, n_agents: int) -> QuantumPlanner:
    """The run config's planner, initialised from the run's planner seed stream."""
    q = config.quantum
    return make_planner(
        q.planner,
        n_agents=n_agents,
        depth=q.depth,
        lr=q.lr,
        kl_weight=config.safety.kl_weight,
        temporal_weight=q.temporal_penalty,
        shots=q.shots,
        mask=q.amplitude_masking,
        seed=Algorithm.seed_for(config.seed, PLANNER_STREAM),
        observation=q.observation,
    )


class Step:
    """What one decision step records: per-step counters, timings, intervention codes."""

    def __init__(self, n: int) -> None:
        self.counters: dict[str, float] = dict.fromkeys(COUNTERS, 0.0)
        self.timings: dict[str, float] = {}
        self.code = np.zeros(n, dtype=np.int64)

    def flag(self, name: str, where: NDArray[Any], counter: str | None = None) -> None:
        """Set intervention bit ``name`` where ``where``; count it in ``counter``."""
        self.code[where] |= INTERVENTION_BITS[name]
        if counter is not None:
            self.counters[counter] += float(np.sum(where))

    def close(self) -> None:
        """Count the failovers (either test) and which test fired."""
        self.counters["failovers"] = float(((self.code & FAILOVER_BITS) > 0).sum())
        for kind in ("neuro", "quantum"):
            bit = INTERVENTION_BITS[f"{kind}_failover"]
            self.counters[f"{kind}_failovers"] = float(((self.code & bit) > 0).sum())


@dataclass
class Proposal:
    """One step's decision before exploration and the shield.

    Attributes:
        inp: The planner's prepared inputs for the observations.
        prior: The rule-based prior over plans ``[n, 64]``.
        prior_a: The prior's action ``[n]``.
        plan_a: The plan's motor suggestion ``[n]``.
        dec: The spiking decision (None: not consulted, or its backend failed).
        neuro_a: The network's own smoothed action (-1: not consulted).
        actions: The fused action ``[n]``.
        ranking: What the shield ranks replacements by ``[n, n_actions]``.
    """

    inp: PlannerInputs
    prior: NDArray[Any]
    prior_a: NDArray[Any]
    plan_a: NDArray[Any]
    dec: Decision | None
    neuro_a: NDArray[Any]
    actions: NDArray[Any]
    ranking: NDArray[Any]


class HybridPolicy(Policy, PortablePolicy, DifferentiablePolicy):
    """The hybrid's trained policy: planner parameters + a network + the layers' settings.

    As a :class:`~qnm_hw.algorithms.base.DifferentiablePolicy` its scores are the spiking
    network's Q-values (:meth:`action_scores`); the rules on top of their argmax are the
    smoothing window, the fusion, the failovers and the shield, and new plans every
    ``replan_every`` steps.

    Built unbound (no backend): :meth:`on` binds it. The settings come from the run config's
    ``[quantum]`` (plans mode, shots, re-planning, mitigation, the observation split:
    :mod:`qnm_hw.hybrid.split`), ``[safety]`` (fusion, failover
    margin, flat-plan test, smoothing, shield, guard, retries, timeout) and ``[env]`` (the
    shield's sensing and speed limits) sections.
    """

    def __init__(
        self, config: Any, planner: QuantumPlanner, network: NetworkSpec, n_agents: int
    ) -> None:
        self.config = config
        self.n_actions = N_ACTIONS
        self._planner = planner
        self.split = planner.split
        self.network = network
        self.n = n_agents
        self.shield_rule = forest_shield(config)
        s = config.safety
        self.planner_energy_j = planner_energy_j(
            planner.classical_ops(config.quantum.shots, config.quantum.replan_every)
        )
        self.qcall: BackendCaller[QuantumBackend] | None = None
        self.ncall: BackendCaller[Runner] | None = None
        self.nbackend: NeuromorphicBackend | None = None
        self._dynamics: Any = None
        self._twin: tuple[Any, Any, SpikingQNetwork] | None = None
        self.mitigation: Stack | None = None
        self.mitigation_setting: Any = None
        self.z = np.zeros(n_agents, dtype=np.int64)
        self.counts: deque[NDArray[Any]] = deque(maxlen=s.smoothing)
        self.step_in_episode = 0
        self.record_raster = False
        #: Whether a recorded episode keeps the hidden layer's spike raster (the report's
        #: raster figure); a port, which never reads it, turns it off: a raster-recording
        #: decision costs more than the decision.
        self.keep_rasters = True

    # -- construction ----------------------------------------------------------------------
    @classmethod
    def from_parts(
        cls, config: Any, network: NetworkSpec, planner_state: dict[str, Any], n_agents: int
    ) -> HybridPolicy:
        """A policy of ``config``'s settings with a given network and planner parameters."""
        planner = build_planner(config, n_agents)
        planner.load_state_dict(planner_state)
        return cls(config, planner, network, n_agents)

    @classmethod
    def from_bundle(cls, bundle: Any) -> HybridPolicy:
        """The policy of a loaded bundle (:func:`qnm_hw.evaluation.bundle.load_bundle`)."""
        n = int(bundle.planner_state["config"]["n_agents"])
        return cls.from_parts(bundle.config, bundle.spec, bundle.planner_state, n)

    # -- binding ---------------------------------------------------------------------------
    def on(
        self,
        quantum_backend: Any,
        neuro_backend: Any,
        *,
        calibration: Any = None,
        mitigation: Any = None,
    ) -> HybridPolicy:
        """Bind to backends (profile names, paths, profiles or backend instances).

        Each backend is built once here; a hung call later replaces it with a fresh one
        (:class:`~qnm_hw.hardware.reliability.BackendCaller`). ``mitigation`` overrides the
        config's ``[quantum] mitigation`` (``auto``: the calibration record's recommendation).
        Returns ``self``.
        """
        self.close()
        self.qcall = BackendCaller(
            lambda _old: quantum.load_backend(quantum_backend, calibration=calibration)
        )
        nbackend = self.nbackend = neuromorphic.load_backend(neuro_backend)
        self._dynamics = None
        self.ncall = BackendCaller(
            lambda old: nbackend.build(self.exec_spec() if old is None else old.spec, self.n)
        )
        self.set_mitigation(self.config.quantum.mitigation if mitigation is None else mitigation)
        return self

    @property
    def planner(self) -> QuantumPlanner:
        """The QAOA (or VQC) planner: its parameters are the policy's quantum half."""
        return self._planner

    @property
    def qbackend(self) -> QuantumBackend:
        """The quantum backend calls go to now (a fresh one after a hung call)."""
        return self._bound(self.qcall).resource

    def set_mitigation(self, setting: Any) -> Stack:
        """Route plan distributions through ``setting``; returns the stack.

        ``setting``: a stack, or ``auto`` (the bound quantum backend's calibration record's
        recommendation for this shot budget).

        Raises:
            ConfigError: ``auto`` without a record that recommends a stack.
        """
        shots = self.config.quantum.shots
        stack = recommend(self.qbackend, shots) if setting == "auto" else as_stack(setting)
        self.mitigation, self.mitigation_setting = stack, setting
        return stack

    def hardware_notes(self) -> dict[str, Any]:
        """The bound quantum backend as this policy uses it: mitigation and the layout.

        ``mitigation``: the setting and the stack it resolved to (``auto``: the calibration
        record's choice); ``layout``: the planner's circuit as compiled on the backend (the
        compile its calls use: cached, so asking costs nothing later).
        """
        backend = self.qbackend
        template = self.planner.template
        c = backend.compile(template)
        ops = c.isa.count_ops()
        assert self.mitigation is not None  # bound: on() set it
        setting = self.mitigation_setting
        if not isinstance(setting, str | list):  # a stack given as such: its name
            setting = self.mitigation.name
        return {
            "mitigation": {"setting": setting, "resolved": self.mitigation.name},
            "layout": {
                "initial_layout": list(c.layout[: template.num_qubits]),
                "measured_qubits": list(c.measured_qubits),
                "optimization_level": int(backend.options.optimization_level),
                "seed_transpiler": backend.options.seed,
                "depth": int(c.isa.depth()),
                "two_qubit_gates": int(sum(n for g, n in ops.items() if g in ("cx", "cz", "ecr"))),
            },
        }

    @property
    def dynamics(self) -> Any:
        """What the bound neuromorphic backend executes, as differentiable dynamics."""
        if self._dynamics is None:
            self._dynamics = self._bound_neuro().dynamics()
        return self._dynamics

    @property
    def runner(self) -> Runner:
        """The spiking runner decisions go to now (a fresh one after a hung call)."""
        return self._bound(self.ncall).resource

    @staticmethod
    def _bound(call: BackendCaller[_R] | None) -> BackendCaller[_R]:
        if call is None:
            raise UserError("the policy is not bound to backends: call policy.on(quantum, neuro)")
        return call

    def exec_spec(self) -> NetworkSpec:
        """The network as executed: without its guard when the guard layer is off."""
        net = self.network
        return net if self.config.safety.spiking_guard else net.replace(guard=None)

    def set_network(self, network: NetworkSpec, *, sync: bool = True) -> None:
        """Execute ``network`` from now on (``sync``: write it into the live runner now)."""
        self.network = network
        if sync and self.ncall is not None:
            self.runner.update_weights(self.exec_spec())

    # -- PortablePolicy --------------------------------------------------------------------
    def policy_spec(self) -> NetworkSpec:
        """The network (with its guard)."""
        return self.network

    def load_policy(self, spec: NetworkSpec, planner_state: dict[str, Any]) -> None:
        """Execute a given network and planner parameters (the runner rebuilt from them)."""
        self.planner.load_state_dict(planner_state)
        self.network = spec
        if self.ncall is not None:
            self.ncall.replace(self._bound_neuro().build(self.exec_spec(), self.n))

    def _bound_neuro(self) -> NeuromorphicBackend:
        self._bound(self.ncall)
        assert self.nbackend is not None
        return self.nbackend

    # -- one decision ----------------------------------------------------------------------
    def reset(self, *, record: bool = False) -> None:
        """Start an episode: the plan clock and the smoothing window."""
        self.record_raster = record and self.keep_rasters
        self.step_in_episode = 0
        self.counts.clear()

    def replans_now(self) -> bool:
        """Whether the next decision samples new plans."""
        return bool(self.step_in_episode % self.config.quantum.replan_every == 0)

    def act(self, obs: NDArray[Any]) -> ActResult:
        """The greedy decision for all agents (evaluation): propose, shield, record."""
        step = Step(self.n)
        prop = self.propose(obs, step, consult_network=True)
        probs = np.eye(N_ACTIONS)[prop.actions]
        actions, shielded, _ = self.shield(prop.actions, obs, prop.ranking, probs, step)
        explored = np.zeros(self.n, dtype=bool)
        return self.result(obs, prop, actions, probs, step, explored, shielded)

    def propose(self, obs: NDArray[Any], step: Step, *, consult_network: bool) -> Proposal:
        """Plan (every ``replan_every`` steps), run the network, smooth, fuse."""
        inp, prior = self._plan_step(obs, step)
        self.inputs = self.network_inputs(obs, self.z)
        prior_scores = prior_policy.action_scores(obs)
        prior_a = prior_policy.prior_actions(obs, prior_scores)
        plan_a = plan_actions(self.z, obs)
        dec = self._spiking_decision(self.inputs, step) if consult_network else None
        neuro_a, actions, ranking = self._network_step(dec, plan_a, prior_a, prior_scores, step)
        step.close()
        return Proposal(inp, prior, prior_a, plan_a, dec, neuro_a, actions, ranking)

    def result(
        self,
        obs: NDArray[Any],
        prop: Proposal,
        actions: NDArray[Any],
        probs: NDArray[Any],
        step: Step,
        explored: NDArray[Any],
        shielded: NDArray[Any],
        *,
        plan_decides: bool = True,
    ) -> ActResult:
        """The step's :class:`ActResult`: gauges (KL, who decided, spikes), trace, counters."""
        self.step_in_episode += 1
        exact = self.planner.distribution(prop.inp)
        gauges = {"kl": float(kl_divergence(exact, prop.prior).mean())}
        plan_a = prop.plan_a if plan_decides else np.full(self.n, -1, dtype=np.int64)
        gauges.update(who_decided(actions, prop.neuro_a, plan_a, prop.prior_a, explored, shielded))
        trace: dict[str, NDArray[Any]] = {
            "z": self.z.copy(),
            "z_probs": exact.astype(np.float32),
            "interventions": step.code,
            # The network's own greedy action (-1: not consulted, or its backend failed): what
            # greedy_actions would answer for this step's rows, so a port labels by it.
            "network_actions": (
                prop.dec.actions.copy() if prop.dec is not None else np.full(self.n, -1)
            ),
        }
        if prop.dec is not None:
            self._decision_gauges(prop.dec, gauges, trace)
        return ActResult(actions, probs, trace, step.counters, step.timings, gauges)

    def _plan_step(self, obs: NDArray[Any], step: Step) -> tuple[PlannerInputs, NDArray[Any]]:
        """The planner's inputs and the prior over plans; new plans every ``replan_every``."""
        # Plan scoring once per step (the prior on the true feasibility even when masking is
        # switched off).
        inp = self.planner.prepare(obs)
        costs, feasible = (
            (inp.costs, inp.feasible) if self.planner.config.mask else self.planner.plan_scores(obs)
        )
        prior = plan_prior(costs, feasible)
        if self.replans_now():
            t0 = time.perf_counter()
            self.z = self._sample_plans(inp, prior, step)
            step.timings["quantum"] = (time.perf_counter() - t0) * 1e3
        return inp, prior

    def _sample_plans(self, inp: PlannerInputs, prior: NDArray[Any], step: Step) -> NDArray[Any]:
        """New plans for all agents: the circuit (retried, with failover) or an ablation."""
        mode = self.config.quantum.plans
        if mode == "classical":  # ablation: the exact optimiser of the circuit's cost, no circuit
            return np.asarray(self.planner.optimal_plans(inp), dtype=np.int64)
        if mode == "prior":  # ablation: the rule-based plan prior's best plan, no circuit
            return np.asarray(prior.argmax(axis=1), dtype=np.int64)
        if mode == "uniform":  # ablation: any feasible plan, uniformly
            u = self.planner.rng.random((self.n, 1)) * inp.feasible.sum(axis=1, keepdims=True)
            return np.asarray((np.cumsum(inp.feasible, axis=1) <= u).sum(axis=1), dtype=np.int64)
        return self._plan(inp, prior.argmax(axis=1), step)

    def _plan(self, inp: PlannerInputs, prior_z: NDArray[Any], step: Step) -> NDArray[Any]:
        """Circuit plans for all agents: one backend call, retried, with failover to the prior."""
        cfg, counters = self.config, step.counters
        outcome = self._bound(self.qcall).call(
            lambda backend: self.planner.sample(
                inp, backend, cfg.quantum.shots, mitigation=self.mitigation
            ),
            retries=cfg.safety.retries,
            timeout_s=self.qbackend.call_timeout_s(cfg.safety.timeout_s),
            validate=_check_plan_sample,
        )
        counters["quantum_retries"] += outcome.attempts - 1
        counters["circuit_executions"] += self.n * outcome.attempts
        counters["shots"] += self.n * outcome.attempts * cfg.quantum.shots
        sample = outcome.value
        if not outcome.ok or sample is None:  # every attempt failed
            counters["quantum_failures"] += 1
            step.flag("quantum_failover", np.ones(self.n, dtype=bool))
            return prior_z.astype(np.int64)
        raw = sample.counts if sample.counts is not None else sample.probs
        step.flag("mask", (raw * ~sample.feasible).sum(axis=1) > 0, "mask_interventions")
        z = sample.z.copy()
        if cfg.safety.fusion:
            p_flat = uniform_fit_p(sample.probs, sample.feasible, cfg.quantum.shots)
            flat = sample.fallback | (p_flat > cfg.safety.flat_plan_alpha)
            z[flat] = prior_z[flat]
            step.flag("quantum_failover", flat)
        return np.asarray(z, dtype=np.int64)

    def _spiking_decision(self, inputs: NDArray[Any], step: Step) -> Decision | None:
        """The spiking network's decision on the backend (None if the backend failed)."""
        s = self.config.safety
        outcome = self._bound(self.ncall).call(
            lambda runner: runner.decide(inputs, raster=self.record_raster),
            retries=s.retries,
            timeout_s=s.timeout_s,
        )
        dec = outcome.value
        if not outcome.ok or dec is None:  # the spiking backend failed: the prior acts
            step.counters["neuro_failures"] += 1
            step.flag("neuro_failover", np.ones(self.n, dtype=bool))
            return None
        step.timings["neuro"] = dec.latency_ms
        step.flag("guard", dec.guard_spikes > 0, "guard_interventions")
        return dec

    def _network_step(
        self,
        dec: Decision | None,
        plan_a: NDArray[Any],
        prior_a: NDArray[Any],
        prior_scores: NDArray[Any],
        step: Step,
    ) -> tuple[NDArray[Any], NDArray[Any], NDArray[Any]]:
        """The network's own action, the fused action, and the ranking the shield uses.

        Returns:
            ``(neuro_a [n] (-1: not consulted), actions [n], ranking [n, n_actions])``; the
            ranking is the network's smoothed counts where it decided, else the prior's scores.
        """
        if dec is None:
            return np.full(self.n, -1, dtype=np.int64), prior_a, prior_scores
        neuro_a, undecided, smoothed = self._smoothed_choice(dec, step)
        actions = neuro_a
        if self.config.safety.fusion:
            vote = fuse(
                smoothed, (plan_a, prior_a, prior_scores), self.config.safety.failover_margin
            )
            step.flag("fusion_override", vote != neuro_a, "fusion_overrides")
            step.flag("neuro_failover", undecided)
            actions = vote
        return neuro_a, actions, np.where(undecided[:, None], prior_scores, smoothed)

    def _smoothed_choice(
        self, dec: Decision, step: Step
    ) -> tuple[NDArray[Any], NDArray[Any], NDArray[Any]]:
        """The network's own action after smoothing, where it did not decide, and the counts.

        Returns:
            ``(actions [n], undecided [n] bool, smoothed [n, n_actions])``: argmax of the
            action spike counts averaged over the last ``smoothing`` decisions; undecided where
            its top two are within ``failover_margin`` spikes (a silent output layer, or a tie).
        """
        self.counts.append(dec.spike_counts.astype(np.float64))
        smoothed = np.mean(self.counts, axis=0)
        actions = smoothed.argmax(axis=1).astype(np.int64)
        step.flag("smoothing", actions != dec.actions, "smoothing_interventions")
        top = np.sort(smoothed, axis=1)
        undecided = top[:, -1] - top[:, -2] <= self.config.safety.failover_margin
        return actions, undecided, smoothed

    def shield(
        self,
        actions: NDArray[Any],
        obs: NDArray[Any],
        ranking: NDArray[Any],
        probs: NDArray[Any],
        step: Step,
    ) -> tuple[NDArray[Any], NDArray[Any], NDArray[Any]]:
        """The shield (last safety layer): replace actions the observation shows unsafe.

        A post-posed shield (Alshiekh et al. 2018, "Safe Reinforcement Learning via
        Shielding", AAAI): an action :func:`~qnm_hw.safety.shield.unsafe_actions` flags is
        replaced by the best-ranked safe action (hover is always safe); this applies to
        exploration too (safe exploration). ``probs`` rows of shielded agents become the
        shield's one-hot choice (in place).

        Returns:
            ``(actions [n], shielded [n] bool, vetoed [n])``: ``vetoed`` is the replaced
            proposal where the shield acted, -1 elsewhere (what a learner learns from).
        """
        vetoed = np.full(self.n, -1, dtype=np.int64)
        if not self.config.safety.shield:
            return actions, np.zeros(self.n, dtype=bool), vetoed
        executed, shielded = self.shield_rule.apply(obs, actions, ranking)
        vetoed[shielded] = actions[shielded]
        probs[shielded] = np.eye(N_ACTIONS)[executed[shielded]]
        step.flag("shield", shielded, "shield_interventions")
        return executed, shielded, vetoed

    def _decision_gauges(
        self, dec: Decision, gauges: dict[str, float], trace: dict[str, NDArray[Any]]
    ) -> None:
        """Gauges and trace entries of the spiking decision."""
        top = np.sort(dec.spike_counts, axis=1)
        gauges["spike_entropy"] = float(dec.spike_entropy.mean())
        gauges["confidence"] = float(dec.confidence.mean())
        gauges["spike_margin"] = float((top[:, -1] - top[:, -2]).mean())
        gauges["tie_rate"] = float((top[:, -1] == top[:, -2]).mean())
        gauges["energy_per_decision_j"] = self.planner_energy_j + float(
            energy_per_decision(dec, self.runner.spec, "snn-45nm").mean()
        )
        trace["spike_counts"] = dec.spike_counts.copy()
        trace["q_values"] = dec.q_values.copy()
        if dec.hidden_raster is not None:
            trace["raster"] = dec.hidden_raster

    # -- DifferentiablePolicy --------------------------------------------------------------
    def action_scores(self, obs: torch.Tensor) -> torch.Tensor:
        """The network's Q-values ``[..., n, 9]`` of ``obs [..., n, OBS_DIM]``, plans in force.

        Computed on the torch twin of the executed network (the bound backend's declared
        dynamics) with its surrogate gradient, as for VDN+SNN; the plans are the last sampled
        (held fixed: the circuit's sampling is not differentiated). So an attack aims at the
        network's own decision given the plans; what it does to the whole pipeline (new plans
        on a re-planning step, the fusion, the shield) is what the evaluation then measures.
        No side effect: the plans, the smoothing window and the runner are left as they are.
        """
        x = self.split.network_observation_tensor(obs.float())
        z = torch.from_numpy(plan_features(self.z).astype(np.float32))
        x = torch.cat([x, z.expand(*x.shape[:-1], z.shape[-1])], dim=-1)
        q, _ = self._score_twin()(x.reshape(-1, x.shape[-1]), surrogate=True)
        return torch.as_tensor(q).reshape(*x.shape[:-1], q.shape[-1])

    def _score_twin(self) -> SpikingQNetwork:
        """The torch twin of the executed network (rebuilt when the network or backend changes)."""
        t = self._twin
        if t is None or t[0] is not self.network or t[1] is not self.dynamics:
            net = SpikingQNetwork(self.exec_spec(), dynamics=self.dynamics).requires_grad_(False)
            t = self._twin = (self.network, self.dynamics, net)
        return t[2]

    # -- explanation -----------------------------------------------------------------------
    def greedy_actions(
        self, obs: NDArray[Any], z: NDArray[Any], *, twin: bool = False
    ) -> NDArray[Any]:
        """Greedy motor actions of the executing network for any number of (o, z) rows.

        Args:
            obs: Observations ``[m, OBS_DIM]``.
            z: Plans ``[m]``.
            twin: Compute them in one batched call on the torch twin of the executed network
                instead of the backend itself. torch-lif reproduces Nengo's spike counts
                exactly (tests/neuromorphic), so this is exact for nengo-cpu and torch-lif and
                fast; it is *not* the Loihi emulator's answer, so porting checks use the backend.
        """
        x = self.network_inputs(obs, z)
        if twin:
            with torch.no_grad():
                net = SpikingQNetwork(self.runner.spec, dynamics=self.dynamics)
                q, _ = net(torch.from_numpy(x), surrogate=False)
            return np.asarray(q.numpy().argmax(axis=1), dtype=np.int64)
        # The runner holds exactly n agents.
        return self._by_agents(x, lambda pad: self.runner.decide(pad).actions, np.int64)

    def network_inputs(self, obs: NDArray[Any], z: NDArray[Any]) -> NDArray[Any]:
        """float32 ``[m, n_in]``: the network's fields of ``obs``, then the plans' features.

        ``[quantum] observation`` decides the fields (:mod:`qnm_hw.hybrid.split`).
        """
        return self.split.network_inputs(obs, z)

    def plan_distributions(self, obs: NDArray[Any]) -> NDArray[Any]:
        """Exact plan distributions for any number of observation rows.

        Agents' parameters cycle with the row index, as in a flattened ``[T, n]`` trace.
        """
        return self._by_agents(obs, self.planner.distribution, np.float64)

    def _by_agents(
        self, rows: NDArray[Any], fn: Callable[[NDArray[Any]], NDArray[Any]], dtype: Any
    ) -> NDArray[Any]:
        """``fn``, which takes exactly ``n`` agents' rows, on any number of rows.

        ``n`` rows at a time, the last chunk zero-padded and its padding dropped.
        """
        out: list[NDArray[Any]] = []
        for start in range(0, max(len(rows), 1), self.n):  # no rows: one call, for the shape
            chunk = rows[start : start + self.n]
            pad = np.zeros((self.n, rows.shape[1]), dtype=np.float32)
            pad[: len(chunk)] = chunk
            out.append(np.asarray(fn(pad))[: len(chunk)])
        return np.asarray(np.concatenate(out), dtype=dtype)

    def explain(self, trace: dict[str, NDArray[Any]]) -> dict[str, Any] | None:
        """The causal decision graph of a recorded episode (:mod:`qnm_hw.metrics.causal`).

        Motor decisions are computed on the torch twin of the executed network (equal to Nengo
        spike for spike; for the Loihi emulator it explains the trained network, not the
        chip's discretisation).
        """
        stride = max(1, trace["obs"].shape[0] * self.n // 256)  # at most ~256 samples
        obs = trace["obs"][::stride].reshape(-1, trace["obs"].shape[-1])  # rows cycle agents
        z = trace["z"][::stride].reshape(-1)
        return causal_graph(
            obs,
            self.plan_distributions,
            lambda o, zz: self.greedy_actions(o, zz, twin=True),
            z,
        )

    def close(self) -> None:
        """Close the simulators and the backend worker (the policy stays, unbound)."""
        for call in (self.ncall, self.qcall):
            if call is not None:
                call.close()
        self.ncall = self.qcall = None


COUNTERS = (
    "mask_interventions",
    "shots",
    "circuit_executions",
    "quantum_retries",
    "quantum_failures",
    "neuro_failures",
    "guard_interventions",
    "smoothing_interventions",
    "fusion_overrides",
    "failovers",
    "neuro_failovers",
    "quantum_failovers",
    "shield_interventions",
)


def _check_plan_sample(sample: Any) -> None:
    z = np.asarray(sample.z)
    probs = np.asarray(sample.probs)
    if z.ndim != 1 or probs.ndim != 2 or not np.isfinite(probs).all():
        raise ValueError("malformed plan sample from the quantum backend")
    if (z < 0).any() or (z >= probs.shape[1]).any():
        raise ValueError("plan index out of range in the quantum backend's result")
