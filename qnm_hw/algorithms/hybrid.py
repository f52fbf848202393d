"""The hybrid quantum-neuromorphic CTDE learner: the paper's Algorithm 1.

pi(a | o) = pi_neuro(a | o, z) * pi_quantum(z | o), per agent, from its own observation only.

One decision, for all agents at once:

1. **Plan** (every ``replan_every`` steps, temporal abstraction for hybrid latency; default 5):
   the QAOA planner scores the 64 plans from each observation, runs all agents' circuits in
   one call on the quantum backend (``shots`` each) and samples z from the measured
   distribution, masked to feasible plans (safety layer 1, amplitude masking). A backend that
   fails or times out is retried with backoff, then the agent fails over to the prior's plan;
   so does an agent whose plan distribution is too flat (normalised entropy above
   ``entropy_threshold``).
2. **Act**: the spiking Q-network runs on the neuromorphic backend (one simulator holding every
   agent) with the observation and the plan's features as input current; its inhibitory
   guard (layer 2) silences the outputs of moves into nearby obstacles and no-fly zones.
   The output spike rates are averaged over the last ``smoothing`` decisions (layer 5).
3. **Fuse** (layer 4): the plan's motor suggestion, the spiking action and the prior's
   action vote; two that agree win, otherwise the spiking action stands. An agent whose
   output layer is irregular (normalised output spike entropy above
   ``irregularity_threshold``) fails over to the prior.
4. Exploration (training only): epsilon-greedy, linear 1.0 -> 0.05 over the run.

Learning (centralised): every transition goes to the spiking DQN's replay with the reward
``r - lambda * cost`` (layer 3, the Lagrangian: dual ascent on the episode cost per agent
against its budget delta * T, so lambda rises while the violation rate exceeds delta and falls
otherwise, clamped to [0, lagrange_max]). After every update the
trainer's weights are copied into the rollout simulator (Nengo: written into the live
simulator, 0.4 ms; the Loihi emulator quantises at build time, so it is rebuilt once per
episode instead), so a Nengo or emulator rollout really runs the trained network. At the
end of an episode the planner takes one parameter-shift gradient step per plan segment on
E[R] - lambda_KL KL(pi || prior) - temporal penalty, where R(z) is the rule-based plan
utility -C(z; o) plus, for the plan the agent chose, the advantage of the segment's return
over a running baseline.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any

import numpy as np
import torch

from qnm_hw.agent import prior as prior_policy
from qnm_hw.agent.causal import causal_graph
from qnm_hw.agent.information import entropy, kl_divergence
from qnm_hw.agent.learner import DQNConfig, ReplayBuffer, SpikingDQN, SpikingQNetwork
from qnm_hw.agent.planner import make_planner
from qnm_hw.agent.plans import (
    N_PLANS,
    PLAN_ALT_TARGET,
    PLAN_CAUTION,
    PLAN_FEATURE_DIM,
    PLAN_HEADING,
    plan_costs,
    plan_features,
    plan_prior,
)
from qnm_hw.agent.reliability import BackendCaller
from qnm_hw.algorithms.base import ActResult, Algorithm, EnvSpec, PortablePolicy, Transition
from qnm_hw.calibration import recommend
from qnm_hw.core.checkpoint import Checkpoint
from qnm_hw.env.layout import N_ACTIONS, OBS_LAYOUT
from qnm_hw.hardware import neuromorphic, quantum
from qnm_hw.hardware.mitigation import Stack, as_stack
from qnm_hw.hardware.neuromorphic import Runner
from qnm_hw.hardware.neuromorphic.energy import energy_per_decision
from qnm_hw.hardware.quantum import QuantumBackend

#: Bits of the per-agent intervention code in the decision trace.
INTERVENTION_BITS = {
    "mask": 1,
    "guard": 2,
    "quantum_failover": 4,
    "fusion_override": 8,
    "smoothing": 16,
    "neuro_failover": 32,
}
_FAILOVER = INTERVENTION_BITS["quantum_failover"] | INTERVENTION_BITS["neuro_failover"]
_HEADING_ACTIONS = np.array([1, 1, 3, 3, 2, 2, 4, 4])  # E, NE, N, NW, W, SW, S, SE -> x+/y+/x-/y-


def plan_actions(z: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """The motor action a plan suggests: its altitude band if far off, else its heading.

    A diagonal heading suggests the move along its first axis (E/NE -> x+, N/NW -> y+, ...);
    a cautious plan with a threat in reach suggests ``evade``.
    """
    height = obs[:, OBS_LAYOUT["position"]][:, 2]
    alt_err = PLAN_ALT_TARGET[z] - height
    act = _HEADING_ACTIONS[PLAN_HEADING[z]]
    act = np.where(alt_err > 0.2, 5, np.where(alt_err < -0.2, 6, act))
    threat = np.maximum.reduce(
        [obs[:, OBS_LAYOUT[k]] for k in ("obstacle_proximity", "nofly_proximity")]
    ).max(axis=1)
    return np.where((PLAN_CAUTION[z] == 1) & (threat >= 0.75), 8, act).astype(np.int64)


class HybridCTDE(Algorithm, PortablePolicy):
    """Quantum latent planner + spiking Q-network, trained centrally, executed per agent."""

    name = "hybrid"
    seed_stream = 11  # the planner's initial parameters
    backend_kinds = ("quantum", "neuromorphic")

    def __init__(self, config: Any, spec: EnvSpec) -> None:
        super().__init__(config, spec)

        q, nc, s, t = config.quantum, config.neuro, config.safety, config.train
        self.n = spec.n_agents
        self.qcall: BackendCaller[QuantumBackend] = BackendCaller(
            lambda _old: quantum.load_backend(q.backend, calibration=q.calibration)
        )
        self.planner = make_planner(
            q.planner,
            n_agents=self.n,
            depth=q.depth,
            lr=q.lr,
            kl_weight=s.kl_weight,
            temporal_weight=q.temporal_penalty,
            shots=q.shots,
            mask=q.amplitude_masking,
            seed=self.stream_seed(),
        )
        self.n_in = spec.obs_dim + PLAN_FEATURE_DIM
        decay = max(1, t.episodes * config.env.max_cycles * self.n)
        self.nbackend = neuromorphic.load_backend(nc.backend)
        # The learner trains through what the backend executes (its declared dynamics: Nengo's
        # LIF, or the Loihi emulator's bit-exact twin).
        self.dynamics = self.nbackend.dynamics()
        self.dqn = SpikingDQN(
            DQNConfig(
                n_in=self.n_in,
                n_out=spec.n_actions,
                n_hidden=nc.n_hidden,
                gamma=t.gamma,
                lr=nc.lr,
                batch_size=t.batch_size,
                buffer_size=nc.replay_size,
                target_every=nc.target_update_every,
                eps_start=t.epsilon_start,
                eps_end=t.epsilon_end,
                eps_decay_steps=decay,
                beta=nc.spike_energy_beta,
                alpha=nc.surrogate_alpha,
                guard=nc.guard,
                steps=nc.steps_per_decision,
                seed=config.seed,
            ),
            dynamics=self.dynamics,
        )
        # A fresh runner (after a hung call) runs the network the abandoned one ran.
        self.ncall: BackendCaller[Runner] = BackendCaller(
            lambda old: self.nbackend.build(self._exec_spec() if old is None else old.spec, self.n)
        )
        self.mitigation = self._mitigation_plan()
        self.lagrange = 0.0
        self.baseline = 0.0  # running mean of plan-segment returns (advantage baseline)
        self.step_in_episode = 0
        self._rates: deque[np.ndarray] = deque(maxlen=s.smoothing)
        self._segments: list[dict[str, np.ndarray]] = []
        self._z = np.zeros(self.n, dtype=np.int64)
        self._seg_obs = np.zeros((self.n, spec.obs_dim), dtype=np.float32)
        self._seg_return = np.zeros(self.n)
        self._ep_cost = 0.0
        self._ep_agent_steps = 0
        self.record_raster = False
        self._stale = False

    @property
    def qbackend(self) -> QuantumBackend:
        """The quantum backend calls go to now (a fresh one after a hung call)."""
        return self.qcall.resource

    @property
    def runner(self) -> Runner:
        """The spiking runner decisions go to now (a fresh one after a hung call)."""
        return self.ncall.resource

    def _mitigation_plan(self) -> Stack:
        """The mitigation stack plan distributions go through (the one mitigation route).

        The config's list, or for ``auto`` the calibration record's recommendation for this
        shot budget (:func:`qnm_hw.calibration.recommend`).
        """
        setting = self.config.quantum.mitigation
        if setting == "auto":
            return recommend(self.qbackend, self.config.quantum.shots)
        return as_stack(setting)

    def _exec_spec(self) -> Any:
        """The trained network as executed: without its guard when the guard layer is off."""
        spec = self.dqn.to_spec()
        return spec if self.config.safety.spiking_guard else spec.replace(guard=None)

    # -- execution (decentralised: only each agent's own observation) ---------------------
    def begin_episode(
        self, obs: np.ndarray, *, explore: bool, episode: int, record: bool = False
    ) -> None:
        """Reset per-episode state: the plan clock, smoothing window and segments."""
        self.record_raster = record
        if self._stale:  # a rebuild-only runner (Loihi emulator) is synced once per episode
            self.runner.update_weights(self._exec_spec())
            self._stale = False
        self.step_in_episode = 0
        self._rates.clear()
        self._segments = []
        self._seg_return[:] = 0.0
        self._ep_cost = 0.0
        self._ep_agent_steps = 0

    def _plan(
        self, inp: Any, prior_z: np.ndarray, counters: dict[str, float]
    ) -> tuple[np.ndarray, np.ndarray]:
        """New plans for all agents: one backend call, retried, with failover to the prior.

        Args:
            inp: The planner's prepared inputs for this step's observations.
            prior_z: The prior's plan per agent (the failover).
            counters: This step's counters, updated in place.
        """
        cfg = self.config

        outcome = self.qcall.call(
            lambda backend: self.planner.sample(
                inp, backend, cfg.quantum.shots, mitigation=self.mitigation
            ),
            retries=cfg.safety.retries,
            timeout_s=cfg.safety.timeout_s,
            validate=_check_plan_sample,
        )
        counters["quantum_retries"] += outcome.attempts - 1
        counters["circuit_executions"] += self.n * outcome.attempts
        counters["shots"] += self.n * outcome.attempts * cfg.quantum.shots
        code = np.zeros(self.n, dtype=np.int64)
        if not outcome.ok:
            counters["quantum_failures"] += 1
            code |= INTERVENTION_BITS["quantum_failover"]
            return prior_z.astype(np.int64), code
        sample = outcome.value
        raw = sample.counts if sample.counts is not None else sample.probs
        masked = (raw * ~sample.feasible).sum(axis=1) > 0
        code[masked] |= INTERVENTION_BITS["mask"]
        counters["mask_interventions"] += float(masked.sum())
        z = sample.z.copy()
        if cfg.safety.fusion:
            flat = entropy(sample.probs) / np.log(N_PLANS) > cfg.safety.entropy_threshold
            z[flat] = prior_z[flat]
            code[flat] |= INTERVENTION_BITS["quantum_failover"]
        return z, code

    def act(self, obs: np.ndarray, *, explore: bool) -> ActResult:
        """Plan (every k steps), run the spiking network, smooth, fuse, explore."""
        cfg, s = self.config, self.config.safety
        counters: dict[str, float] = {k: 0.0 for k in _COUNTERS}
        timings: dict[str, float] = {}
        code = np.zeros(self.n, dtype=np.int64)
        # Plan scoring once per step: the planner's inputs, and the prior over plans (on the
        # true feasibility even when masking is switched off).
        inp = self.planner.prepare(obs)
        costs, feasible = (inp.costs, inp.feasible) if self.planner.config.mask else plan_costs(obs)
        prior = plan_prior(costs, feasible)
        if self.step_in_episode % cfg.quantum.replan_every == 0:
            self._close_segment()
            t0 = time.perf_counter()
            self._z, plan_code = self._plan(inp, prior.argmax(axis=1), counters)
            timings["quantum"] = (time.perf_counter() - t0) * 1e3
            code |= plan_code
            self._seg_obs = obs.copy()
        inputs = np.concatenate([obs, plan_features(self._z)], axis=1).astype(np.float32)
        outcome = self.ncall.call(
            lambda runner: runner.decide(inputs, raster=self.record_raster),
            retries=s.retries,
            timeout_s=s.timeout_s,
        )
        prior_a = prior_policy.prior_actions(obs)
        if not outcome.ok:  # the spiking backend failed: the conservative prior acts
            counters["neuro_failures"] += 1
            code |= INTERVENTION_BITS["neuro_failover"]
            actions = prior_a
            dec = None
        else:
            dec = outcome.value
            timings["neuro"] = dec.latency_ms
            counters["guard_interventions"] += float((dec.guard_spikes > 0).sum())
            code[dec.guard_spikes > 0] |= INTERVENTION_BITS["guard"]
            self._rates.append(dec.q_values.astype(np.float64))
            smoothed = np.mean(self._rates, axis=0)
            actions = smoothed.argmax(axis=1).astype(np.int64)
            changed = actions != dec.actions
            counters["smoothing_interventions"] += float(changed.sum())
            code[changed] |= INTERVENTION_BITS["smoothing"]
            if s.fusion:
                plan_a = plan_actions(self._z, obs)
                vote = np.where(plan_a == prior_a, plan_a, actions)
                irregular = dec.spike_entropy / np.log2(N_ACTIONS) > s.irregularity_threshold
                vote = np.where(irregular, prior_a, vote)
                over = vote != actions
                counters["fusion_overrides"] += float((over & ~irregular).sum())
                code[over & ~irregular] |= INTERVENTION_BITS["fusion_override"]
                code[irregular] |= INTERVENTION_BITS["neuro_failover"]
                actions = vote
        counters["failovers"] = float(((code & _FAILOVER) > 0).sum())
        eps = self.dqn.epsilon if explore else 0.0
        if explore:
            rand = self.dqn.rng.random(self.n) < eps
            actions = np.where(rand, self.dqn.rng.integers(0, N_ACTIONS, self.n), actions)
        probs = np.full((self.n, N_ACTIONS), eps / N_ACTIONS)
        probs[np.arange(self.n), actions] += 1.0 - eps
        self._inputs = inputs
        self.step_in_episode += 1
        exact = self.planner.distribution(inp)
        gauges = {"kl": float(kl_divergence(exact, prior).mean())}
        trace: dict[str, np.ndarray] = {
            "z": self._z.copy(),
            "z_probs": exact.astype(np.float32),
            "interventions": code,
        }
        if dec is not None:
            gauges["spike_entropy"] = float(dec.spike_entropy.mean())
            gauges["confidence"] = float(dec.confidence.mean())
            gauges["energy_per_decision_j"] = float(
                energy_per_decision(dec, self.runner.spec).mean()
            )
            trace["spike_counts"] = dec.spike_counts.copy()
            trace["q_values"] = dec.q_values.copy()
            if dec.hidden_raster is not None:
                trace["raster"] = dec.hidden_raster
        return ActResult(actions, probs, trace, counters, timings, gauges)

    # -- learning (centralised) --------------------------------------------------------------
    def observe(self, tr: Transition) -> dict[str, float]:
        """Store the step in replay (Lagrangian-shaped reward) and run the DQN updates."""
        alive = tr.alive
        shaped = tr.rewards - self.lagrange * tr.costs
        self._seg_return += np.where(alive, shaped, 0.0)
        self._ep_cost += float(tr.costs[alive].sum())
        self._ep_agent_steps += int(alive.sum())
        if alive.any():
            nxt = np.concatenate([tr.next_obs, plan_features(self._z)], axis=1)
            self.dqn.observe(
                self._inputs[alive],
                tr.actions[alive],
                shaped[alive],
                nxt[alive].astype(np.float32),
                tr.terminated[alive],
            )
        losses: dict[str, float] = {}
        for _ in range(self.config.train.updates_per_step):
            losses = self.dqn.update() or losses
        if losses and self.runner.cheap_weight_sync:
            self.runner.update_weights(self._exec_spec())
        self._stale = (self._stale or bool(losses)) and not self.runner.cheap_weight_sync
        return losses

    def _close_segment(self) -> None:
        if self.step_in_episode > 0:
            self._segments.append(
                {"obs": self._seg_obs.copy(), "z": self._z.copy(), "ret": self._seg_return.copy()}
            )
        self._seg_return[:] = 0.0

    def end_episode(self, episode_metrics: dict[str, float]) -> dict[str, float]:
        """Planner gradient steps on the episode's plan segments; the Lagrange update."""
        self._close_segment()
        s = self.config.safety
        rate = self._ep_cost / max(self._ep_agent_steps, 1)
        if s.lagrangian:
            # Dual ascent on the episode cost per agent against its budget delta * T
            # (Lagrangian safe RL, e.g. Ray et al. 2019): lambda <- [lambda + lr (J_c - d)]_0^max.
            steps = self._ep_agent_steps / self.n
            excess = (rate - s.delta) * steps
            self.lagrange = float(
                np.clip(self.lagrange + s.lagrange_lr * excess, 0.0, s.lagrange_max)
            )
        objective, grad_norm = [], []
        for seg in self._segments:
            costs, _ = plan_costs(seg["obs"])
            rewards = -costs
            adv = (seg["ret"] - self.baseline) / max(1.0, abs(self.baseline))
            rewards[np.arange(self.n), seg["z"]] += adv
            self.baseline += 0.05 * (float(seg["ret"].mean()) - self.baseline)
            on_backend = self.config.quantum.gradient_on == "backend"
            step = self.planner.step(
                seg["obs"],
                rewards,
                method="parameter-shift",
                backend=self.qbackend if on_backend else None,
                shots=None if not on_backend or self.qbackend.exact else self.config.quantum.shots,
            )
            objective.append(float(step.objective.mean()))
            grad_norm.append(float(step.grad_norm.mean()))
        self._segments = []
        return {
            "lagrange": self.lagrange,
            "epsilon": self.dqn.epsilon,
            "planner_objective": float(np.mean(objective)) if objective else 0.0,
            "planner_grad_norm": float(np.mean(grad_norm)) if grad_norm else 0.0,
        }

    # -- porting -----------------------------------------------------------------------------
    def load_policy(self, spec: Any, planner_state: dict[str, Any]) -> None:
        """Execute a given policy (e.g. from a bundle): a network spec and planner parameters.

        The rollout simulator is rebuilt from ``spec`` (without its guard when the guard layer
        is off); the learner is left alone, so this is for evaluation and porting.
        """
        self.planner.load_state_dict(planner_state)
        if not self.config.safety.spiking_guard:
            spec = spec.replace(guard=None)
        self.ncall.replace(self.nbackend.build(spec, self.n))

    def policy_spec(self) -> Any:
        """The trained spiking network as a :class:`~qnm_hw.hardware.neuromorphic.NetworkSpec`."""
        return self.dqn.to_spec()

    # -- explanation -----------------------------------------------------------------------
    def greedy_actions(self, obs: np.ndarray, z: np.ndarray, *, twin: bool = False) -> np.ndarray:
        """Greedy motor actions of the executing network for any number of (o, z) rows.

        Args:
            obs: Observations ``[m, OBS_DIM]``.
            z: Plans ``[m]``.
            twin: Compute them in one batched call on the backend's differentiable twin (its
                declared dynamics) instead of the backend itself: exact spike for spike for
                nengo-cpu and torch-lif (Nengo's LIF) and for loihi-emu (its bit-exact twin,
                tests/neuromorphic/test_loihi_twin.py), and fast.
        """
        x = np.concatenate([obs, plan_features(z)], axis=1).astype(np.float32)
        if twin:
            with torch.no_grad():
                net = SpikingQNetwork(self.runner.spec, dynamics=self.dynamics)
                q, _ = net(torch.from_numpy(x), surrogate=False)
            return q.numpy().argmax(axis=1).astype(np.int64)
        out = np.empty(len(x), dtype=np.int64)
        for start in range(0, len(x), self.n):  # the runner holds exactly n agents
            chunk = x[start : start + self.n]
            pad = np.zeros((self.n, x.shape[1]), dtype=np.float32)
            pad[: len(chunk)] = chunk
            out[start : start + len(chunk)] = self.runner.decide(pad).actions[: len(chunk)]
        return out

    def plan_distributions(self, obs: np.ndarray) -> np.ndarray:
        """Exact plan distributions for any number of observation rows.

        Agents' parameters cycle with the row index, as in a flattened ``[T, n]`` trace.
        """
        out = np.empty((len(obs), 64))
        for start in range(0, len(obs), self.n):
            chunk = obs[start : start + self.n]
            pad = np.zeros((self.n, obs.shape[1]), dtype=np.float32)
            pad[: len(chunk)] = chunk
            out[start : start + len(chunk)] = self.planner.distribution(pad)[: len(chunk)]
        return out

    def explain(self, trace: dict[str, np.ndarray]) -> dict[str, Any] | None:
        """The causal decision graph of a recorded episode (see :mod:`qnm_hw.agent.causal`).

        Motor decisions are computed on the backend's twin (equal to what it executes, spike for
        spike, Loihi emulator included).
        """
        stride = max(1, trace["obs"].shape[0] * self.n // 256)  # at most ~256 samples
        obs = trace["obs"][::stride].reshape(-1, trace["obs"].shape[-1])  # rows cycle agents
        z = trace["z"][::stride].reshape(-1)
        # On the backend's twin: exact, one batched call, and an explanation never depends on a
        # backend that may be failing or slow.
        return causal_graph(
            obs,
            self.plan_distributions,
            lambda o, zz: self.greedy_actions(o, zz, twin=True),
            z,
        )

    # -- checkpoints -----------------------------------------------------------------------
    def checkpoint(self) -> Checkpoint:
        """Weights, optimiser, replay, planner parameters, multiplier and every RNG state."""
        tensors, meta = self.dqn.state_dict()
        arrays = self.dqn.buffer.to_arrays()
        state = {
            "dqn": meta,
            "planner": self.planner.state_dict(),
            "quantum_backend_rng": self.qbackend.rng_state(),
            "lagrange": self.lagrange,
            "baseline": self.baseline,
        }
        return Checkpoint(tensors=tensors, arrays=arrays, state=state)

    def restore(self, ckpt: Checkpoint) -> None:
        """Inverse of :meth:`checkpoint`; the rollout simulator gets the restored weights."""
        self.dqn.load_state_dict(ckpt.tensors, ckpt.state["dqn"])
        self.dqn.buffer = ReplayBuffer.from_arrays(ckpt.arrays)
        self.planner.load_state_dict(ckpt.state["planner"])
        self.qbackend.set_rng_state(ckpt.state["quantum_backend_rng"])
        self.lagrange = float(ckpt.state["lagrange"])
        self.baseline = float(ckpt.state["baseline"])
        self.runner.update_weights(self._exec_spec())

    def close(self) -> None:
        """Close the simulators and the backend worker."""
        self.ncall.close()
        self.qcall.close()


_COUNTERS = (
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
)


def _check_plan_sample(sample: Any) -> None:
    z = np.asarray(sample.z)
    probs = np.asarray(sample.probs)
    if z.ndim != 1 or probs.ndim != 2 or not np.isfinite(probs).all():
        raise ValueError("malformed plan sample from the quantum backend")
    if (z < 0).any() or (z >= probs.shape[1]).any():
        raise ValueError("plan index out of range in the quantum backend's result")
