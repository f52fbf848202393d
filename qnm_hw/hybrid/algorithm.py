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
   (``quantum.plans``): ``classical`` takes the exact classical optimiser of the cost the
   circuit encodes (:meth:`~qnm_hw.hybrid.planner.QuantumPlanner.optimal_plans`, no circuit),
   ``prior`` the argmax of the rule-based plan prior (what ``classical`` was before issue 33),
   ``uniform`` a uniformly random feasible plan. ``quantum.observation = "split"`` gives the
   planner the mission fields and the network the reactive ones (:mod:`qnm_hw.hybrid.split`).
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
   (:func:`qnm_hw.spiking.guard.safe_speed_threshold`, which the guard now uses too).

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
  (:mod:`qnm_hw.spiking.learner`). Exploration restarts at ``demo_epsilon``.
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

from typing import Any

import numpy as np

from qnm_hw.algorithms.base import ActResult, Algorithm, EnvSpec, SeedBatched, Transition
from qnm_hw.core.checkpoint import Checkpoint
from qnm_hw.core.lockstep import Member
from qnm_hw.env.layout import N_ACTIONS
from qnm_hw.hardware import neuromorphic
from qnm_hw.hardware.neuromorphic import Runner
from qnm_hw.hardware.quantum import QuantumBackend
from qnm_hw.hybrid.config import neuro_of, quantum_of, safety_of
from qnm_hw.hybrid.planner import QuantumPlanner
from qnm_hw.hybrid.plans import N_PLANS, PLAN_FEATURE_DIM
from qnm_hw.hybrid.policy import PLANNER_STREAM, HybridPolicy, PortablePolicy, Step, build_planner
from qnm_hw.hybrid.split import observation_split
from qnm_hw.spiking.guard import safe_speed_threshold
from qnm_hw.spiking.learner import DQNConfig, ReplayBuffer, SpikingDQN, network_from_state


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


def learner_config(config: Any, spec: EnvSpec) -> DQNConfig:
    """The hybrid's spiking-DQN settings for a run config on an environment.

    Epsilon decays over the episodes after the demonstrations; the input width and fields
    follow ``[quantum] observation`` (:mod:`qnm_hw.hybrid.split`: 45 inputs unsplit, 31 split);
    the minibatch is ``[train] batch_size``, grown with the fleet by ``replay_ratio``
    (:meth:`~qnm_hw.core.config.TrainConfig.batch_for`).
    The one mapping from the
    ``[neuro]``/``[train]`` sections to :class:`DQNConfig`: the learner is built from it, and
    ``qnm-hw calibrate --neuro`` calibrates for the network it describes
    (:func:`qnm_hw.spiking.learner.initial_network`).
    """
    nc, t = config.neuro, config.train
    rl_episodes = max(1, t.episodes - nc.demo_episodes)
    eps_start = nc.demo_epsilon if nc.demo_episodes > 0 else t.epsilon_start
    split = observation_split(config.quantum.observation)
    full = split.mode == "full"
    return DQNConfig(
        n_in=spec.obs_dim + PLAN_FEATURE_DIM if full else split.n_network_inputs,
        n_out=spec.n_actions,
        n_hidden=nc.n_hidden,
        gamma=t.gamma,
        lr=nc.lr,
        batch_size=t.batch_for(spec.n_agents),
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
        obs_fields=None if full else split.network_fields,
    )


class HybridCTDE(Algorithm, PortablePolicy, SeedBatched):
    """The hybrid's learner: a :class:`HybridPolicy` plus what training it needs.

    The policy (planner, network, fusion, smoothing, shield) decides; this class adds
    exploration, demonstrations, replay and the spiking DQN, the planner's REINFORCE steps
    and the Lagrangian, and keeps the policy's network in step with the learner's weights.
    """

    name = "hybrid"
    seed_stream = PLANNER_STREAM  # the planner's initial parameters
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

    @classmethod
    def demonstration_episodes(cls, config: Any) -> int:
        """The first ``[neuro] demo_episodes`` (at most all of them): the prior acts."""
        return min(config.neuro.demo_episodes, config.train.episodes)

    def __init__(self, config: Any, spec: EnvSpec) -> None:
        super().__init__(config, spec)
        q = config.quantum
        self.n = spec.n_agents
        nbackend = neuromorphic.load_backend(config.neuro.backend)
        # The learner trains through what the backend executes (its declared dynamics: Nengo's
        # LIF, or the Loihi emulator's bit-exact twin).
        self.dynamics = nbackend.dynamics()
        self.dqn = SpikingDQN(learner_config(config, spec), dynamics=self.dynamics)
        planner = build_planner(config, self.n)
        self.policy = HybridPolicy(config, planner, self.dqn.to_spec(), self.n)
        self.policy.on(q.backend, nbackend, calibration=q.calibration)
        self.lagrange = 0.0
        self.baseline = SegmentBaseline(spec.obs_dim)
        self._segments: list[dict[str, np.ndarray]] = []
        self._seg_obs = np.zeros((self.n, spec.obs_dim), dtype=np.float32)
        self._seg_return = np.zeros(self.n)
        self._ep_cost = 0.0
        self._ep_agent_steps = 0
        self._episode = 0
        self._demo = False
        self._vetoed = np.full(self.n, -1, dtype=np.int64)
        self._stale = False

    # -- what the policy holds, for the PortablePolicy promise and the tests ----------------
    @property
    def planner(self) -> QuantumPlanner:
        """The policy's quantum planner."""
        return self.policy.planner

    @property
    def qbackend(self) -> QuantumBackend:
        """The quantum backend calls go to now (a fresh one after a hung call)."""
        return self.policy.qbackend

    @property
    def runner(self) -> Runner:
        """The spiking runner decisions go to now (a fresh one after a hung call)."""
        return self.policy.runner

    @property
    def mitigation(self) -> Any:
        """The mitigation stack plan distributions go through."""
        return self.policy.mitigation

    def backends(self) -> dict[str, Any]:
        """The policy's quantum and neuromorphic backends (for the run's provenance)."""
        return {"quantum": self.qbackend, "neuromorphic": self.policy.nbackend}

    def hardware_notes(self) -> dict[str, dict[str, Any]]:
        """What ``auto`` resolved to and the planner's layout (the policy's ``hardware_notes``)."""
        return {"quantum": self.policy.hardware_notes()}

    def decision_scores(self) -> HybridPolicy:
        """The policy object: it decides, and declares its scores (the executed network's)."""
        return self.policy

    # -- execution (decentralised: only each agent's own observation) ---------------------
    def begin_episode(
        self, obs: np.ndarray, *, explore: bool, episode: int, record: bool = False
    ) -> None:
        """Reset per-episode state: the plan clock, smoothing window and segments."""
        self._episode = episode
        self._demo = explore and episode < neuro_of(self.config).demo_episodes
        if self._stale:  # a rebuild-only runner (Loihi emulator) is synced once per episode
            self.policy.set_network(self.dqn.to_spec())
            self._stale = False
        self.policy.reset(record=record)
        self._segments = []
        self._seg_return[:] = 0.0
        self._ep_cost = 0.0
        self._ep_agent_steps = 0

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
        """The policy's proposal, exploration (training), the shield; segments for REINFORCE."""
        pol = self.policy
        if pol.replans_now():
            self._close_segment()
            self._seg_obs = obs.copy()
        step = Step(self.n)
        # Demonstration episodes: the prior acts (the network is not consulted).
        prop = pol.propose(obs, step, consult_network=not self._demo)
        actions, probs, explored = self._explore(prop.actions, explore)
        actions, shielded, self._vetoed = pol.shield(actions, obs, prop.ranking, probs, step)
        # The prior is the actor in a demonstration: the plan's agreement is no decision.
        return pol.result(
            obs, prop, actions, probs, step, explored, shielded, plan_decides=not self._demo
        )

    # -- learning (centralised) --------------------------------------------------------------
    def join_seed_batch(self, member: Member) -> None:
        """Take the spiking DQN's updates together with ``member``'s other seeds.

        Only the DQN's updates are shared (:meth:`SpikingDQN.stacked_update
        <qnm_hw.spiking.learner.SpikingDQN.stacked_update>`: one stacked window per update for
        all seeds); decisions, plans and the planner's steps stay each seed's own.
        """
        self.dqn.join_seed_batch(member)

    def observe(self, tr: Transition) -> dict[str, float]:
        """Store the step (Lagrangian-shaped reward) as replay or demonstration; DQN updates.

        A proposal the shield vetoed is stored as a transition of its own with the step's
        reward less ``shield_penalty`` (the shield's punishment signal, Alshiekh et al. 2018),
        so the network learns not to pick it instead of never seeing that it did.
        """
        alive = tr.alive
        shaped = tr.rewards - self.lagrange * tr.costs
        self._seg_return += np.where(alive, shaped, 0.0)
        self._ep_cost += float(tr.costs[alive].sum())
        self._ep_agent_steps += int(alive.sum())
        if alive.any():
            self._store(tr, alive, shaped)
        if self._demo:  # demonstrations are learned from after the last demo episode
            return {}
        losses: dict[str, float] = {}
        for _ in range(self.config.train.updates_per_step):
            losses = self.dqn.update() or losses
        if losses:
            self._sync_weights()
        return losses

    def _store(self, tr: Transition, alive: np.ndarray, shaped: np.ndarray) -> None:
        inputs = self.policy.inputs
        nxt = self.policy.network_inputs(tr.next_obs, self.policy.z)
        store = self.dqn.observe_demo if self._demo else self.dqn.observe
        store(inputs[alive], tr.actions[alive], shaped[alive], nxt[alive], tr.terminated[alive])
        vetoed = alive & (self._vetoed >= 0)
        if vetoed.any() and not self._demo:
            punished = shaped[vetoed] - self.config.safety.shield_penalty
            self.dqn.observe(
                inputs[vetoed], self._vetoed[vetoed], punished, nxt[vetoed], tr.terminated[vetoed]
            )

    def _sync_weights(self) -> None:
        """Copy the learner's weights into the rollout simulator (or mark it stale)."""
        cheap = self.runner.cheap_weight_sync
        self.policy.set_network(self.dqn.to_spec(), sync=cheap)
        self._stale = not cheap

    def _close_segment(self) -> None:
        if self.policy.step_in_episode > 0:
            self._segments.append(
                {
                    "obs": self._seg_obs.copy(),
                    "z": self.policy.z.copy(),
                    "ret": self._seg_return.copy(),
                }
            )
        self._seg_return[:] = 0.0

    def end_episode(self, episode_metrics: dict[str, float]) -> dict[str, float]:
        """The Lagrange update; the planner's policy-gradient steps; the DQfD warm start."""
        self._close_segment()
        self._update_lagrange()
        out = {"lagrange": self.lagrange, "epsilon": self.dqn.epsilon}
        if not self._demo and quantum_of(self.config).plans == "circuit":
            out.update(self._train_planner())
        neuro = neuro_of(self.config)
        if self._demo and self._episode == neuro.demo_episodes - 1:
            losses = self.dqn.pretrain(neuro.pretrain_updates)
            self._sync_weights()
            out.update({f"pretrain_{k}": v for k, v in losses.items()})
        self._segments = []
        return out

    def _update_lagrange(self) -> None:
        """Dual ascent on the episode cost per agent against its budget delta * T.

        Lagrangian safe RL (e.g. Ray et al. 2019): lambda <- [lambda + lr (J_c - d)]_0^max.
        """
        s = safety_of(self.config)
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
        q = quantum_of(self.config)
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

    # -- the policy's promises, through it ---------------------------------------------------
    def load_policy(self, spec: Any, planner_state: dict[str, Any]) -> None:
        """Execute a given policy (e.g. from a bundle); the learner is left alone."""
        self.policy.load_policy(spec, planner_state)

    def policy_spec(self) -> Any:
        """The trained spiking network as a :class:`~qnm_hw.hardware.neuromorphic.NetworkSpec`."""
        return self.dqn.to_spec()

    def greedy_actions(self, obs: np.ndarray, z: np.ndarray, *, twin: bool = False) -> np.ndarray:
        """:meth:`HybridPolicy.greedy_actions` of the executing network."""
        return self.policy.greedy_actions(obs, z, twin=twin)

    def network_inputs(self, obs: np.ndarray, z: np.ndarray) -> np.ndarray:
        """:meth:`HybridPolicy.network_inputs`."""
        return self.policy.network_inputs(obs, z)

    def plan_distributions(self, obs: np.ndarray) -> np.ndarray:
        """:meth:`HybridPolicy.plan_distributions`."""
        return self.policy.plan_distributions(obs)

    def explain(self, trace: dict[str, np.ndarray]) -> dict[str, Any] | None:
        """:meth:`HybridPolicy.explain`: the causal decision graph of a recorded episode."""
        return self.policy.explain(trace)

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
        self.policy.set_network(self.dqn.to_spec())

    @classmethod
    def policy_from_checkpoint(cls, config: Any, ckpt: Checkpoint, dynamics: Any) -> HybridPolicy:
        """The trained policy of a checkpoint, unbound: no env, learner or backend is built.

        ``dynamics``: what the network was trained through (the training profile's declared
        dynamics); the network states the constants they imply.
        """
        meta = ckpt.state["dqn"]
        network = network_from_state(DQNConfig(**meta["config"]), ckpt.tensors, dynamics)
        n = int(ckpt.state["planner"]["config"]["n_agents"])
        return HybridPolicy.from_parts(config, network, ckpt.state["planner"], n)

    def close(self) -> None:
        """Close the simulators and the backend worker."""
        self.policy.close()
