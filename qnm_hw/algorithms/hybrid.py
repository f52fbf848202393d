"""The hybrid quantum-neuromorphic CTDE learner: the paper's Algorithm 1.

pi(a | o) = pi_neuro(a | o, z) * pi_quantum(z | o), per agent, from its own observation only.

One decision, for all agents at once (:meth:`HybridCTDE.act`, in named steps):

1. **Plan** (every ``replan_every`` steps, temporal abstraction for hybrid latency; default 5):
   the QAOA planner scores the 64 plans from each observation, runs all agents' circuits in
   one call on the quantum backend (``shots`` each) and samples z from the measured
   distribution, masked to feasible plans (safety layer 1, amplitude masking). A backend that
   fails or times out is retried with backoff, then the agent fails over to the prior's plan;
   so does an agent whose plan distribution is flat: a G-test cannot tell its ``shots`` from a
   uniform draw over the feasible plans (p above ``flat_plan_alpha``), what a decohered
   device outputs. Why a test and not an entropy threshold: the earlier bound (normalised
   entropy above 0.95) fired on 6-10% of the trained hybrid's evaluation decisions at the
   paper preset, rising over training as the planner approached its smooth prior. Ablations
   (``quantum.plans``): ``classical`` takes the argmax of the rule-based plan prior (no
   circuit), ``uniform`` a uniformly random feasible plan.
2. **Act**: the spiking Q-network runs on the neuromorphic backend (one simulator holding every
   agent) with the observation and the plan's features as input current; its inhibitory
   guard (layer 2) silences the outputs of moves into nearby obstacles and no-fly zones.
   Q is the population-coded readout of the output layer (8 LIF neurons per action by
   default; :mod:`qnm_hw.hardware.neuromorphic.spec`), averaged over the last ``smoothing``
   decisions (layer 5).
3. **Fuse** (layer 4): the spiking action stands where the network decided. Where it did not
   (its smoothed top-two action spike counts within ``failover_margin`` spikes: a tie), the
   plan's motor suggestion settles the tie if it is among the tied actions, else the prior's
   vote; a silent output layer (every action tied) fails over to the prior (:func:`fuse`
   has the measured reason).
4. Exploration (training only): epsilon-greedy, linear to 0.05 over the run.
5. **Shield** (layer 6, ``safety.shield``): an action unsafe in some forest consistent with
   the observation (:func:`qnm_hw.safety.shield.unsafe_actions`: a move into an adjacent
   obstacle, no-fly cell or UAV, one that would end the step faster than ``v_safe``, or an
   evade that may repeat such a move along the current heading) is replaced by the
   best-ranked safe action (the network's smoothed counts; the prior's scores where the
   network did not decide). Why: the trained hybrid of the population readout
   violated twice as often as the prior at the paper preset (0.108 vs 0.054 per agent-step,
   seed 0), and smoothing over past decisions can outvote the guard's veto; with a shield
   that blocked speeding only where an obstacle was in sight, 95% of the remaining violations
   (3 seeds) were velocity ones that a fast move brought into view
   (:func:`qnm_hw.agent.guard.safe_speed_threshold`, which the guard now uses too).

Who decided is logged per step (gauges ``decided_shield``, ``decided_explore``,
``decided_neuro``, ``decided_plan``, ``decided_prior``: the share of agents whose final action
was the shield's replacement, else a random exploration draw, else the spiking network's own
argmax, else the plan's suggestion, else the prior's), so ``metrics.csv`` says per episode
whose policy the hybrid executed.

Learning (centralised):

* **Demonstrations, then RL** (DQfD, Hester et al. 2018): in the first ``demo_episodes``
  training episodes the rule-based prior acts and its transitions go to the spiking DQN's
  demonstration buffer; after the last one the network is pre-trained on them
  (``pretrain_updates``; TD plus DQfD's large-margin loss), then RL proceeds with every
  minibatch mixing demonstrations and the agent's own replay
  (:mod:`qnm_hw.agent.learner`). Exploration restarts at ``demo_epsilon``.
* Every transition goes to replay with the reward ``r - lambda * cost`` (layer 3, the
  Lagrangian: dual ascent on the episode cost per agent against its budget delta * T, so
  lambda rises while the violation rate exceeds delta and falls otherwise, clamped to
  [0, lagrange_max]). After every update the trainer's weights are copied into the rollout
  simulator (Nengo: written into the live simulator, 0.4 ms; the Loihi emulator quantises at
  build time, so it is rebuilt once per episode instead), so a Nengo or emulator rollout
  really runs the trained network.
* **The planner learns from the environment**: each plan is credited with the shaped return
  of its segment (the ``replan_every`` steps it was held). At the end of an episode the
  planner takes one REINFORCE step per segment (Williams 1992) with a learned baseline
  (a linear value of the observation, :class:`SegmentBaseline`): the per-plan reward handed to
  the planner is ``A / pi(z)`` on the chosen plan and 0 elsewhere, so the gradient of
  ``E_pi[R]`` is ``A grad log pi(z)``, computed by parameter-shift with all agents' shifted
  circuits in one call. ``KL(pi || prior)`` to the rule-based plan prior enters only as the
  regulariser (``kl_weight``), never as the reward: the plan cost no longer defines the
  reward, so what the planner learns comes from returns.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any

import numpy as np
import torch

from qnm_hw.agent import prior as prior_policy
from qnm_hw.agent.causal import causal_graph
from qnm_hw.agent.guard import safe_speed_threshold
from qnm_hw.agent.information import kl_divergence, uniform_fit_p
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
from qnm_hw.hardware.neuromorphic.energy import energy_per_decision, planner_energy_j
from qnm_hw.hardware.quantum import QuantumBackend

#: Bits of the per-agent intervention code in the decision trace.
INTERVENTION_BITS = {
    "mask": 1,
    "guard": 2,
    "quantum_failover": 4,
    "fusion_override": 8,
    "smoothing": 16,
    "neuro_failover": 32,
    "shield": 64,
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


def fuse(
    smoothed: np.ndarray,
    votes: tuple[np.ndarray, np.ndarray, np.ndarray],
    margin: float,
) -> np.ndarray:
    """Layer 4: the network decides; the plan and the prior settle only its ties.

    Where the network's top actions tie (within ``margin`` spikes) the tie goes to the plan's
    suggestion if it is among them, else to the prior's action if it is, else to the tied
    action the prior scores best; a network whose every action ties (a silent output layer)
    fails over to the prior's action. Why not a majority that overrides a decided network:
    with "plan and prior agree -> they win" the trained hybrid lost 18.6 return (95% CI [10.6,
    26.5], 3 seeds at the paper preset; that design's ``--ablate fusion`` row) to the network
    alone, and the network's own argmax was the final action in only 79% of decisions; the
    paper's fusion "dynamically weights" the modules, and a network that decided carries the
    weight.

    Args:
        smoothed: The network's smoothed action counts ``[n, n_actions]``; its action is the
            argmax (lowest index on ties), and it did not decide where its top two are within
            ``margin``.
        votes: ``(plan_a, prior_a, prior_scores)``: the plan's suggestion and the prior's
            action ``[n]``, and the prior's action scores ``[n, n_actions]``.
        margin: Spikes within which actions tie.

    Returns:
        The fused actions ``[n]``.
    """
    plan_a, prior_a, prior_scores = votes
    rows = np.arange(len(smoothed))
    tied = smoothed >= smoothed.max(axis=1, keepdims=True) - margin
    pick = np.where(tied[rows, prior_a], prior_a, np.where(tied, prior_scores, -np.inf).argmax(1))
    pick = np.where(tied[rows, plan_a], plan_a, pick)
    pick = np.where(tied.all(axis=1), prior_a, pick)
    return np.where(tied.sum(axis=1) > 1, pick, smoothed.argmax(axis=1)).astype(np.int64)


def who_decided(
    final: np.ndarray,
    neuro: np.ndarray,
    plan: np.ndarray,
    prior: np.ndarray,
    explored: np.ndarray,
    shielded: np.ndarray | None = None,
) -> dict[str, float]:
    """Shares of agents whose final action came from each source, in order of precedence.

    The shield first (it replaced the action), then a random exploration draw; then the
    spiking network's own (smoothed) argmax; then the plan's motor suggestion; then the prior
    (``neuro`` is -1 where the network was not consulted). The five shares sum to 1 (every
    final action is one of these).
    """
    shielded = np.zeros(len(final), dtype=bool) if shielded is None else shielded
    out = {"decided_shield": float(shielded.mean())}
    out["decided_explore"] = float((explored & ~shielded).mean())
    left = ~explored & ~shielded
    for name, source in (("neuro", neuro), ("plan", plan), ("prior", prior)):
        took = left & (final == source)
        out[f"decided_{name}"] = float(took.mean())
        left &= ~took
    return out


class SegmentBaseline:
    """A learned baseline of plan-segment returns: ``b(o) = w . [o, 1]``, fit by SGD.

    The variance-reducing baseline of REINFORCE (Williams 1992; Sutton & Barto 2018, 13.4):
    the advantage of a plan is its segment's return minus the value expected from where the
    segment started. ``scale`` is a running RMS of returns, so advantages are unit-free.
    """

    def __init__(self, n_features: int, lr: float = 0.01) -> None:
        self.w = np.zeros(n_features + 1)
        self.lr = lr
        self.scale = 1.0

    def _phi(self, obs: np.ndarray) -> np.ndarray:
        return np.concatenate([obs, np.ones((len(obs), 1))], axis=1)

    def advantage(self, obs: np.ndarray, ret: np.ndarray) -> np.ndarray:
        """``(ret - b(obs)) / scale`` per agent."""
        return (ret - self._phi(obs) @ self.w) / self.scale

    def update(self, obs: np.ndarray, ret: np.ndarray) -> None:
        """One SGD step on the squared error of the scaled returns; update the scale."""
        self.scale = float(np.sqrt(0.95 * self.scale**2 + 0.05 * np.mean(ret**2))) or 1.0
        phi = self._phi(obs)
        err = (ret - phi @ self.w) / self.scale
        self.w += self.lr * self.scale * (phi.T @ err) / len(obs)

    def state(self) -> dict[str, Any]:
        """JSON-able state."""
        return {"w": self.w.tolist(), "scale": self.scale}

    def load(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`state`."""
        self.w = np.asarray(state["w"], dtype=np.float64)
        self.scale = float(state["scale"])


class _Step:
    """What one decision step records: per-step counters, timings, intervention codes."""

    def __init__(self, n: int) -> None:
        self.counters: dict[str, float] = {k: 0.0 for k in _COUNTERS}
        self.timings: dict[str, float] = {}
        self.code = np.zeros(n, dtype=np.int64)

    def flag(self, name: str, where: np.ndarray, counter: str | None = None) -> None:
        """Set intervention bit ``name`` where ``where``; count it in ``counter``."""
        self.code[where] |= INTERVENTION_BITS[name]
        if counter is not None:
            self.counters[counter] += float(np.sum(where))


def learner_config(config: Any, spec: EnvSpec) -> DQNConfig:
    """The hybrid's spiking-DQN settings for a run config on an environment.

    Epsilon decays over the episodes after the demonstrations. The one mapping from the
    ``[neuro]``/``[train]`` sections to :class:`DQNConfig`: the learner is built from it, and
    ``qnm-hw calibrate --neuro`` calibrates for the network it describes
    (:func:`qnm_hw.agent.learner.initial_network`).
    """
    nc, t = config.neuro, config.train
    rl_episodes = max(1, t.episodes - nc.demo_episodes)
    eps_start = nc.demo_epsilon if nc.demo_episodes > 0 else t.epsilon_start
    return DQNConfig(
        n_in=spec.obs_dim + PLAN_FEATURE_DIM,
        n_out=spec.n_actions,
        n_hidden=nc.n_hidden,
        gamma=t.gamma,
        lr=nc.lr,
        batch_size=t.batch_size,
        buffer_size=nc.replay_size,
        target_every=nc.target_update_every,
        eps_start=eps_start,
        eps_end=min(t.epsilon_end, eps_start),
        eps_decay_steps=max(1, rl_episodes * config.env.max_cycles * spec.n_agents),
        beta=nc.spike_energy_beta,
        alpha=nc.surrogate_alpha,
        guard=nc.guard,
        guard_velocity=safe_speed_threshold(spec.v_max, spec.v_safe),
        steps=nc.steps_per_decision,
        seed=config.seed,
        population=nc.population,
        dueling=nc.dueling,
        advantage_scale=nc.advantage_scale,
        demo_margin=nc.demo_margin,
        demo_weight=nc.demo_weight,
        demo_ratio=nc.demo_ratio,
        demo_size=nc.replay_size,
        count_margin=nc.count_margin,
        count_margin_weight=nc.count_margin_weight,
    )


class HybridCTDE(Algorithm, PortablePolicy):
    """Quantum latent planner + spiking Q-network, trained centrally, executed per agent."""

    name = "hybrid"
    seed_stream = 11  # the planner's initial parameters
    shields_itself = True  # [safety] shield; its vetoed proposals are learned from in observe
    backend_kinds = ("quantum", "neuromorphic")

    @classmethod
    def notes(cls, config: Any) -> list[str]:
        """Says so when every training episode is a demonstration (the network never acts)."""
        demos, episodes = config.neuro.demo_episodes, config.train.episodes
        if demos < episodes:
            return []
        return [
            f"all {episodes} training episode(s) are the prior's demonstrations "
            f"([neuro] demo_episodes = {demos}): the spiking network is pre-trained on them "
            "but never acts or learns from its own actions, so any backend pair trains the "
            f"same; give --episodes above {demos} or lower [neuro] demo_episodes"
        ]

    def __init__(self, config: Any, spec: EnvSpec) -> None:
        super().__init__(config, spec)

        q, s = config.quantum, config.safety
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
        # Modelled 45 nm classical cost of the planner per decision and agent, added to the
        # network's (qnm_hw.hardware.neuromorphic.energy; counted at q.shots shots).
        self.planner_energy_j = planner_energy_j(
            self.planner.classical_ops(q.shots, q.replan_every)
        )
        self.n_in = spec.obs_dim + PLAN_FEATURE_DIM
        self.nbackend = neuromorphic.load_backend(config.neuro.backend)
        # The learner trains through what the backend executes (its declared dynamics: Nengo's
        # LIF, or the Loihi emulator's bit-exact twin).
        self.dynamics = self.nbackend.dynamics()
        self.dqn = self._make_learner(config, spec)
        # A fresh runner (after a hung call) runs the network the abandoned one ran.
        self.ncall: BackendCaller[Runner] = BackendCaller(
            lambda old: self.nbackend.build(self._exec_spec() if old is None else old.spec, self.n)
        )
        self.mitigation = self._mitigation_plan()
        self.lagrange = 0.0
        self.baseline = SegmentBaseline(spec.obs_dim)
        self.step_in_episode = 0
        self._counts: deque[np.ndarray] = deque(maxlen=s.smoothing)
        self._segments: list[dict[str, np.ndarray]] = []
        self._z = np.zeros(self.n, dtype=np.int64)
        self._seg_obs = np.zeros((self.n, spec.obs_dim), dtype=np.float32)
        self._seg_return = np.zeros(self.n)
        self._ep_cost = 0.0
        self._ep_agent_steps = 0
        self._episode = 0
        self._demo = False
        self._vetoed = np.full(self.n, -1, dtype=np.int64)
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

    def _make_learner(self, config: Any, spec: EnvSpec) -> Any:
        """The spiking DQN (:func:`learner_config`), trained through the backend's dynamics."""
        return SpikingDQN(learner_config(config, spec), dynamics=self.dynamics)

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
        self._episode = episode
        self._demo = explore and episode < self.config.neuro.demo_episodes
        if self._stale:  # a rebuild-only runner (Loihi emulator) is synced once per episode
            self.runner.update_weights(self._exec_spec())
            self._stale = False
        self.step_in_episode = 0
        self._counts.clear()
        self._segments = []
        self._seg_return[:] = 0.0
        self._ep_cost = 0.0
        self._ep_agent_steps = 0

    def _sample_plans(self, inp: Any, prior: np.ndarray, step: _Step) -> np.ndarray:
        """New plans for all agents: the circuit (retried, with failover) or an ablation."""
        mode = self.config.quantum.plans
        if mode == "classical":  # ablation: the rule-based plan prior's best plan, no circuit
            return prior.argmax(axis=1).astype(np.int64)
        if mode == "uniform":  # ablation: any feasible plan, uniformly
            u = self.planner.rng.random((self.n, 1)) * inp.feasible.sum(axis=1, keepdims=True)
            return (np.cumsum(inp.feasible, axis=1) <= u).sum(axis=1).astype(np.int64)
        return self._plan(inp, prior.argmax(axis=1), step)

    def _plan(self, inp: Any, prior_z: np.ndarray, step: _Step) -> np.ndarray:
        """Circuit plans for all agents: one backend call, retried, with failover to the prior.

        Args:
            inp: The planner's prepared inputs for this step's observations.
            prior_z: The prior's plan per agent (the failover).
            step: This step's record, updated in place.
        """
        cfg, counters = self.config, step.counters

        outcome = self.qcall.call(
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
        if not outcome.ok:
            counters["quantum_failures"] += 1
            step.flag("quantum_failover", np.ones(self.n, dtype=bool))
            return prior_z.astype(np.int64)
        sample = outcome.value
        raw = sample.counts if sample.counts is not None else sample.probs
        step.flag("mask", (raw * ~sample.feasible).sum(axis=1) > 0, "mask_interventions")
        z = sample.z.copy()
        if cfg.safety.fusion:
            p_flat = uniform_fit_p(sample.probs, sample.feasible, cfg.quantum.shots)
            flat = sample.fallback | (p_flat > cfg.safety.flat_plan_alpha)
            z[flat] = prior_z[flat]
            step.flag("quantum_failover", flat)
        return z

    def _spiking_decision(self, inputs: np.ndarray, step: _Step) -> Any:
        """The spiking network's decision on the backend (None if the backend failed)."""
        s = self.config.safety
        outcome = self.ncall.call(
            lambda runner: runner.decide(inputs, raster=self.record_raster),
            retries=s.retries,
            timeout_s=s.timeout_s,
        )
        if not outcome.ok:  # the spiking backend failed: the conservative prior acts
            step.counters["neuro_failures"] += 1
            step.flag("neuro_failover", np.ones(self.n, dtype=bool))
            return None
        dec = outcome.value
        step.timings["neuro"] = dec.latency_ms
        step.flag("guard", dec.guard_spikes > 0, "guard_interventions")
        return dec

    def _smoothed_choice(self, dec: Any, step: _Step) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The network's own action after smoothing, where it did not decide, and the counts.

        Returns:
            ``(actions [n], undecided [n] bool, smoothed [n, n_actions])``: argmax of the
            action spike counts averaged over the last ``smoothing`` decisions; undecided where
            its top two are within ``failover_margin`` spikes (a silent output layer, or a tie).
        """
        self._counts.append(dec.spike_counts.astype(np.float64))
        smoothed = np.mean(self._counts, axis=0)
        actions = smoothed.argmax(axis=1).astype(np.int64)
        step.flag("smoothing", actions != dec.actions, "smoothing_interventions")
        top = np.sort(smoothed, axis=1)
        undecided = top[:, -1] - top[:, -2] <= self.config.safety.failover_margin
        return actions, undecided, smoothed

    def _fuse(
        self,
        smoothed: np.ndarray,
        neuro_a: np.ndarray,
        votes: tuple[np.ndarray, np.ndarray, np.ndarray],
        undecided: np.ndarray,
        step: _Step,
    ) -> np.ndarray:
        """Layer 4 (:func:`fuse`), with its interventions recorded."""
        vote = fuse(smoothed, votes, self.config.safety.failover_margin)
        step.flag("fusion_override", vote != neuro_a, "fusion_overrides")
        step.flag("neuro_failover", undecided)
        return vote

    def _explore(self, actions: np.ndarray, explore: bool) -> tuple[np.ndarray, np.ndarray, Any]:
        """Epsilon-greedy (training only): actions, their distribution, which were random."""
        eps = self.dqn.epsilon if explore and not self._demo else 0.0
        rand = np.zeros(self.n, dtype=bool)
        if eps > 0:
            rand = self.dqn.rng.random(self.n) < eps
            actions = np.where(rand, self.dqn.rng.integers(0, N_ACTIONS, self.n), actions)
        probs = np.full((self.n, N_ACTIONS), eps / N_ACTIONS)
        probs[np.arange(self.n), actions] += 1.0 - eps
        return actions, probs, rand

    def act(self, obs: np.ndarray, *, explore: bool) -> ActResult:
        """Plan (every k steps), run the spiking network, smooth, fuse, explore, shield."""
        step = _Step(self.n)
        inp, prior = self._plan_step(obs, step)
        self._inputs = np.concatenate([obs, plan_features(self._z)], axis=1).astype(np.float32)
        prior_scores = prior_policy.action_scores(obs)
        prior_a = prior_policy.prior_actions(obs, prior_scores)
        plan_a = plan_actions(self._z, obs)
        # Demonstration episodes: the prior acts (the network is not consulted).
        dec = None if self._demo else self._spiking_decision(self._inputs, step)
        neuro_a, actions, ranking = self._network_step(dec, plan_a, prior_a, prior_scores, step)
        step.counters["failovers"] = float(((step.code & _FAILOVER) > 0).sum())
        for kind in ("neuro", "quantum"):  # which test fired: the network's, or the planner's
            bit = INTERVENTION_BITS[f"{kind}_failover"]
            step.counters[f"{kind}_failovers"] = float(((step.code & bit) > 0).sum())
        actions, probs, explored = self._explore(actions, explore)
        actions, shielded = self._shield(actions, obs, ranking, probs, step)
        self.step_in_episode += 1
        exact = self.planner.distribution(inp)
        gauges = {"kl": float(kl_divergence(exact, prior).mean())}
        if self._demo:  # the prior is the actor: the plan's agreement is no decision of its own
            plan_a = np.full(self.n, -1, dtype=np.int64)
        gauges.update(who_decided(actions, neuro_a, plan_a, prior_a, explored, shielded))
        trace: dict[str, np.ndarray] = {
            "z": self._z.copy(),
            "z_probs": exact.astype(np.float32),
            "interventions": step.code,
        }
        if dec is not None:
            self._decision_gauges(dec, gauges, trace)
        return ActResult(actions, probs, trace, step.counters, step.timings, gauges)

    def _plan_step(self, obs: np.ndarray, step: _Step) -> tuple[Any, np.ndarray]:
        """The planner's inputs and the prior over plans; new plans every ``replan_every``."""
        # Plan scoring once per step (the prior on the true feasibility even when masking is
        # switched off).
        inp = self.planner.prepare(obs)
        costs, feasible = (inp.costs, inp.feasible) if self.planner.config.mask else plan_costs(obs)
        prior = plan_prior(costs, feasible)
        if self.step_in_episode % self.config.quantum.replan_every == 0:
            self._close_segment()
            t0 = time.perf_counter()
            self._z = self._sample_plans(inp, prior, step)
            step.timings["quantum"] = (time.perf_counter() - t0) * 1e3
            self._seg_obs = obs.copy()
        return inp, prior

    def _network_step(
        self,
        dec: Any,
        plan_a: np.ndarray,
        prior_a: np.ndarray,
        prior_scores: np.ndarray,
        step: _Step,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
            votes = (plan_a, prior_a, prior_scores)
            actions = self._fuse(smoothed, neuro_a, votes, undecided, step)
        return neuro_a, actions, np.where(undecided[:, None], prior_scores, smoothed)

    def _shield(
        self,
        actions: np.ndarray,
        obs: np.ndarray,
        ranking: np.ndarray,
        probs: np.ndarray,
        step: _Step,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The shield (last safety layer): replace actions the observation shows unsafe.

        A post-posed shield (Alshiekh et al. 2018, "Safe Reinforcement Learning via
        Shielding", AAAI): an action :func:`~qnm_hw.safety.shield.unsafe_actions` flags (a move
        into an adjacent obstacle, no-fly cell or UAV, or one that speeds up into a velocity
        violation) is replaced by the best-ranked safe action (hover is always safe); this
        applies to exploration too (safe exploration). ``probs`` rows of shielded agents
        become the shield's one-hot choice. The vetoed action is remembered: :meth:`observe`
        stores it as a transition of its own with the step's reward less ``shield_penalty``
        (the shield's punishment signal, Alshiekh et al.), so the network learns not to pick
        it instead of never seeing that it did.

        Returns:
            ``(actions [n], shielded [n] bool)``.
        """
        self._vetoed[:] = -1
        if not self.config.safety.shield:
            return actions, np.zeros(self.n, dtype=bool)
        executed, shielded = self.spec.shield().apply(obs, actions, ranking)
        self._vetoed[shielded] = actions[shielded]
        probs[shielded] = np.eye(N_ACTIONS)[executed[shielded]]
        step.flag("shield", shielded, "shield_interventions")
        return executed, shielded

    def _decision_gauges(self, dec: Any, gauges: dict[str, float], trace: dict) -> None:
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

    # -- learning (centralised) --------------------------------------------------------------
    def observe(self, tr: Transition) -> dict[str, float]:
        """Store the step (Lagrangian-shaped reward) as replay or demonstration; DQN updates."""
        alive = tr.alive
        shaped = tr.rewards - self.lagrange * tr.costs
        self._seg_return += np.where(alive, shaped, 0.0)
        self._ep_cost += float(tr.costs[alive].sum())
        self._ep_agent_steps += int(alive.sum())
        if alive.any():
            nxt = np.concatenate([tr.next_obs, plan_features(self._z)], axis=1)
            nxt = nxt.astype(np.float32)
            store = self.dqn.observe_demo if self._demo else self.dqn.observe
            store(
                self._inputs[alive],
                tr.actions[alive],
                shaped[alive],
                nxt[alive],
                tr.terminated[alive],
            )
            vetoed = alive & (self._vetoed >= 0)
            if vetoed.any() and not self._demo:
                punished = shaped[vetoed] - self.config.safety.shield_penalty
                self.dqn.observe(
                    self._inputs[vetoed],
                    self._vetoed[vetoed],
                    punished,
                    nxt[vetoed],
                    tr.terminated[vetoed],
                )
        if self._demo:  # demonstrations are learned from after the last demo episode
            return {}
        losses: dict[str, float] = {}
        for _ in range(self.config.train.updates_per_step):
            losses = self.dqn.update() or losses
        if losses:
            self._sync_weights()
        return losses

    def _sync_weights(self) -> None:
        """Copy the learner's weights into the rollout simulator (or mark it stale)."""
        if self.runner.cheap_weight_sync:
            self.runner.update_weights(self._exec_spec())
        else:
            self._stale = True

    def _close_segment(self) -> None:
        if self.step_in_episode > 0:
            self._segments.append(
                {"obs": self._seg_obs.copy(), "z": self._z.copy(), "ret": self._seg_return.copy()}
            )
        self._seg_return[:] = 0.0

    def end_episode(self, episode_metrics: dict[str, float]) -> dict[str, float]:
        """The Lagrange update; the planner's policy-gradient steps; the DQfD warm start."""
        self._close_segment()
        self._update_lagrange()
        out = {"lagrange": self.lagrange, "epsilon": self.dqn.epsilon}
        if not self._demo and self.config.quantum.plans == "circuit":
            out.update(self._train_planner())
        if self._demo and self._episode == self.config.neuro.demo_episodes - 1:
            losses = self.dqn.pretrain(self.config.neuro.pretrain_updates)
            self._sync_weights()
            out.update({f"pretrain_{k}": v for k, v in losses.items()})
        self._segments = []
        return out

    def _update_lagrange(self) -> None:
        """Dual ascent on the episode cost per agent against its budget delta * T.

        Lagrangian safe RL (e.g. Ray et al. 2019): lambda <- [lambda + lr (J_c - d)]_0^max.
        """
        s = self.config.safety
        if not s.lagrangian:
            return
        rate = self._ep_cost / max(self._ep_agent_steps, 1)
        excess = (rate - s.delta) * (self._ep_agent_steps / self.n)
        self.lagrange = float(np.clip(self.lagrange + s.lagrange_lr * excess, 0.0, s.lagrange_max))

    def _train_planner(self) -> dict[str, float]:
        """One REINFORCE step per plan segment, credited with the segment's return.

        The reward handed to the planner is ``A / pi(z)`` on the chosen plan (0 elsewhere), so
        its expected-reward gradient is ``A grad log pi(z)`` (the score-function estimator);
        ``pi(z)`` is clipped below at 0.05 to bound the importance weight.
        """
        q = self.config.quantum
        on_backend = q.gradient_on == "backend"
        objective, grad_norm, advantages = [], [], []
        rows = np.arange(self.n)
        for seg in self._segments:
            adv = self.baseline.advantage(seg["obs"], seg["ret"])
            self.baseline.update(seg["obs"], seg["ret"])
            pi = self.planner.distribution(seg["obs"])[rows, seg["z"]]
            rewards = np.zeros((self.n, N_PLANS))
            rewards[rows, seg["z"]] = adv / np.maximum(pi, 0.05)
            step = self.planner.step(
                seg["obs"],
                rewards,
                method="parameter-shift",
                backend=self.qbackend if on_backend else None,
                shots=None if not on_backend or self.qbackend.exact else q.shots,
            )
            objective.append(float(step.objective.mean()))
            grad_norm.append(float(step.grad_norm.mean()))
            advantages.append(float(np.abs(adv).mean()))
        mean = lambda v: float(np.mean(v)) if v else 0.0  # noqa: E731
        return {
            "planner_objective": mean(objective),
            "planner_grad_norm": mean(grad_norm),
            "planner_abs_advantage": mean(advantages),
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
            twin: Compute them in one batched call on the torch twin of the executed network
                instead of the backend itself. torch-lif reproduces Nengo's spike counts
                exactly (tests/neuromorphic), so this is exact for nengo-cpu and torch-lif and
                fast; it is *not* the Loihi emulator's answer, so porting checks use the backend.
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

        Motor decisions are computed on the torch twin of the executed network (equal to Nengo
        spike for spike; for the Loihi emulator it explains the trained network, not the
        chip's discretisation).
        """
        stride = max(1, trace["obs"].shape[0] * self.n // 256)  # at most ~256 samples
        obs = trace["obs"][::stride].reshape(-1, trace["obs"].shape[-1])  # rows cycle agents
        z = trace["z"][::stride].reshape(-1)
        # On the torch twin: exact for nengo-cpu and torch-lif, one batched call, and an
        # explanation never depends on a backend that may be failing or slow.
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
        arrays = {**self.dqn.buffer.to_arrays(), **self.dqn.demos.to_arrays("demo_")}
        state = {
            "dqn": meta,
            "planner": self.planner.state_dict(),
            "quantum_backend_rng": self.qbackend.rng_state(),
            "lagrange": self.lagrange,
            "baseline": self.baseline.state(),
        }
        return Checkpoint(tensors=tensors, arrays=arrays, state=state)

    def restore(self, ckpt: Checkpoint) -> None:
        """Inverse of :meth:`checkpoint`; the rollout simulator gets the restored weights."""
        self.dqn.load_state_dict(ckpt.tensors, ckpt.state["dqn"])
        self.dqn.buffer = ReplayBuffer.from_arrays(ckpt.arrays)
        self.dqn.demos = ReplayBuffer.from_arrays(ckpt.arrays, "demo_")
        self.planner.load_state_dict(ckpt.state["planner"])
        self.qbackend.set_rng_state(ckpt.state["quantum_backend_rng"])
        self.lagrange = float(ckpt.state["lagrange"])
        self.baseline.load(ckpt.state["baseline"])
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
