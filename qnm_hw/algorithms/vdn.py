"""VDN: value decomposition by summation (Sunehag et al. 2018), PyMARL style.

Q_tot(s, a) = sum_i Q_i(o_i, a_i), trained end to end on the team TD error

    L = mean_b (r_team + gamma (1 - done) Q_tot^-(s', argmax_a' Q(o', a')) - Q_tot(s, a))^2

with ``r_team`` the sum of the agents' rewards (the task is cooperative: the agents share the
coverage). Agents act greedily on their own Q_i (decentralised execution: ``act`` sees only the
observations); epsilon-greedy exploration in training.

Choices (PyMARL ``qmix.yaml`` defaults, Samvelyan et al. 2019, unless said):

* agent network: one MLP obs+agent-id -> 64 -> 64 -> Q over 9 actions, shared by all agents
  (PyMARL shares one agent network with the one-hot id appended; it uses a GRU of width 64 over
  the episode, we use a feed-forward MLP on the current observation, whose sensors already
  carry the local history the task needs, and sample single joint steps from the replay);
* RMSprop lr 5e-4, alpha 0.99, eps 1e-5, gradient-norm clip 10, double-Q targets;
* target network copied every 200 episodes and epsilon linear from ``[train]``'s start to its
  end (1.0 -> 0.05) over 50,000 environment steps (PyMARL's ``target_update_interval`` and
  ``epsilon_anneal_time``), each **scaled to the run's budget by its share of PyMARL's run**
  (``schedule = "budget"``, below; ``"literal"`` takes the numbers as written;
  ``target_update_unit = "updates"`` counts learner updates instead of episodes,
  ``epsilon_anneal_steps = 0`` anneals over the run);
* from ``[train]`` (shared by every algorithm of a comparison): gamma, batch size, updates per
  step;
* time-limit truncation is not terminal (PyMARL bootstraps at its ``episode_limit``); an agent
  that crashed (terminated) contributes Q_i = 0 from then on;
* the safety cost is a metric only: the reward is not shaped.

The schedule, decided before any run of issue 33's protocol. PyMARL's two values belong to its
``t_max`` of 2,050,000 environment steps. Taken literally at the paper preset's 10,000 steps
(200 episodes of 50) the one target copy comes after the last episode, so every TD target is the
initial network's, and epsilon ends at 0.81: a learner that cannot learn, which issue 33 forbids
(every learned baseline must beat random). Scaled by the source's own proportions: epsilon
anneals over 50,000 / 2,050,000 = 2.4% of the run's steps (244 of 10,000: about five episodes,
then 0.05, as PyMARL spends 97.6% of its run at 0.05); the target is copied every 200 of
PyMARL's episodes, 200 / (2,050,000 / 60) = 0.59% of its run's episodes (60 steps: SMAC 3m's
``episode_limit``, the shortest of SMAC's maps; 8m's and 3s5z's, 120 and 150, give 1.2% and
1.5%, 2-3 of the paper preset's episodes, and most battles end before the limit, which shortens
it again), so 1.2 of the paper preset's episodes, rounded to 1, with a floor of one copy per
episode (in the ``updates`` unit, one episode's updates). PyMARL's learner makes one update per
episode, so the same share of its updates is the same interval. Another rule considered: epsilon
over the run (the paper's linear schedule, the hybrid's) keeps 50% random actions halfway
through, where PyMARL explores at 0.05 for all but 2.4%; kept selectable
(``epsilon_anneal_steps=0``), and the protocol's tuning, not this file, may choose among listed
alternatives. Measured on the tiny forest (``python -m bench.qmix_schedule``; 30 episodes of 30
steps, final greedy coverage over 5 evaluation episodes, seeds 0/1/2; there the budget schedule
anneals over 22 steps and copies every episode): QMIX budget 0.73/0.88/0.67, literal
0.65/0.86/0.64; VDN budget 0.67/0.48/0.41, literal 0.46/0.70/0.67; random 0.42/0.36/0.35
(earlier, a copy every 200 updates and epsilon over the run: QMIX 0.71/0.86/0.62, VDN
0.57/0.57/0.71). Neither budget is the paper preset's: what the schedule gives there is for the
protocol's validation runs to show.

Deviations from PyMARL, each with its reason: a feed-forward agent network instead of its GRU
(above); single joint steps sampled from the replay instead of whole episodes (no recurrent
state to unroll); replay capacity 50,000 joint steps instead of 5,000 episodes (the same order
of steps at these budgets).

Subclasses change one piece each: :mod:`~qnm_hw.algorithms.qmix` the mixer,
:mod:`~qnm_hw.algorithms.vdn_snn` the agent network.
"""

from __future__ import annotations

import copy
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
import torch
from pydantic import Field

from qnm_hw.algorithms.base import (
    ActResult,
    Algorithm,
    DifferentiablePolicy,
    EnvSpec,
    Transition,
)
from qnm_hw.algorithms.networks import (
    MLP,
    JointReplay,
    TorchState,
    agent_inputs,
    dense_macs,
    grad_norm_clip,
    hard_update,
    linear_schedule,
    load_learner,
    save_learner,
    seeded_torch,
)
from qnm_hw.core.checkpoint import Checkpoint
from qnm_hw.core.config import PosInt, Prob, Section
from qnm_hw.hardware.neuromorphic.energy import dense_energy_j

#: PyMARL's QMIX/VDN run that the two schedule values belong to (``qmix.yaml``): its
#: environment steps, and the episode length its 200-episode target interval is counted in (SMAC
#: 3m's ``episode_limit``; see the module docstring).
PYMARL_T_MAX = 2_050_000
PYMARL_EPISODE_STEPS = 60


class VDNConfig(Section):
    """``[algorithms.vdn]``: PyMARL's defaults (Rashid et al. 2018; Samvelyan et al. 2019).

    Attributes:
        lr: RMSprop learning rate (PyMARL 0.0005).
        optim_alpha: RMSprop smoothing (PyMARL 0.99).
        optim_eps: RMSprop epsilon (PyMARL 1e-5).
        hidden: Agent network hidden width (PyMARL ``rnn_hidden_dim`` 64; here a 2-layer MLP).
        target_update_every: Units of ``target_update_unit`` between target copies in PyMARL's
            run (200; see ``schedule``).
        target_update_unit: ``episodes`` (PyMARL's ``target_update_interval``) or ``updates``.
        epsilon_anneal_steps: Environment steps of PyMARL's run over which epsilon falls from
            ``[train]``'s start to its end (50,000; see ``schedule``; 0: the run's steps).
        schedule: ``budget``: the two values above scaled to this run's budget by their share
            of PyMARL's run (2,050,000 steps of 60-step episodes): epsilon over 2.4% of the
            run's steps, a copy every 0.59% of its episodes (or updates), at least one
            episode apart; ``literal``: the values as written (at 10,000 steps, no copy before
            the last episode and epsilon 0.81 at the end).
        grad_clip: Gradient-norm clip (PyMARL 10).
        double_q: Double Q-learning targets (PyMARL ``double_q: True``).
        buffer_size: Replay capacity in joint steps (PyMARL: 5000 episodes).
    """

    lr: Annotated[float, Field(gt=0.0, le=10.0)] = 5e-4
    optim_alpha: Prob = 0.99
    optim_eps: Annotated[float, Field(gt=0.0, le=1.0)] = 1e-5
    hidden: PosInt = 64
    target_update_every: PosInt = 200
    target_update_unit: Literal["updates", "episodes"] = "episodes"
    epsilon_anneal_steps: Annotated[int, Field(ge=0, le=10**9)] = 50_000
    schedule: Literal["budget", "literal"] = "budget"
    grad_clip: Annotated[float, Field(gt=0.0, le=1e6)] = 10.0
    double_q: bool = True
    buffer_size: PosInt = 50_000


#: The integer counters a VDN-family checkpoint holds.
COUNTERS = ("n_steps", "n_updates", "n_episodes")


class VDN(Algorithm, DifferentiablePolicy):
    """Value decomposition networks: Q_tot is the sum of per-agent Q-values."""

    name = "vdn"
    seed_stream = 7
    #: Its subclasses' settings need not extend VDN's (VDN+SNN and its twin: their own).
    Config: ClassVar[type[Section]] = VDNConfig

    def __init__(self, config: Any, spec: EnvSpec) -> None:
        super().__init__(config, spec)
        self.n, self.n_in = spec.n_agents, spec.obs_dim + spec.n_agents
        seed = self.stream_seed()
        self.rng = np.random.default_rng(seed)
        with seeded_torch(seed):
            self.agent = self.make_agent()
            self.mixer = self.make_mixer()
        self.target_agent = copy.deepcopy(self.agent)
        self.target_mixer = copy.deepcopy(self.mixer)
        self.params = list(self.agent.parameters()) + list(self.mixer.parameters())
        self.opt = self.make_optimizer()
        self.replay = JointReplay(self.hp.buffer_size, self.n, spec.obs_dim, spec.state_dim)
        self.total_steps = max(1, config.train.episodes * config.env.max_cycles)
        self.epsilon_span, self.target_interval = self._schedule()
        self.n_steps = 0
        self.n_updates = 0
        self.n_episodes = 0

    # -- the pieces subclasses replace ---------------------------------------------------------
    def make_agent(self) -> torch.nn.Module:
        """The shared agent network: obs + one-hot id -> Q-values."""
        return MLP(self.n_in, self.spec.n_actions, (self.hp.hidden, self.hp.hidden))

    def make_mixer(self) -> torch.nn.Module:
        """The mixing network: a plain sum for VDN."""
        return SumMixer()

    def make_optimizer(self) -> torch.optim.Optimizer:
        """RMSprop as in PyMARL."""
        hp = self.hp
        return torch.optim.RMSprop(self.params, lr=hp.lr, alpha=hp.optim_alpha, eps=hp.optim_eps)

    def agent_q(self, net: torch.nn.Module, x: torch.Tensor, *, train: bool) -> torch.Tensor:
        """Q-values ``[rows, n_actions]`` of ``net`` on inputs ``[rows, n_in]``."""
        return net(x)

    def extra_loss(self) -> torch.Tensor | float:
        """A term added to the TD loss of the last :meth:`agent_q` call (none for VDN)."""
        return 0.0

    def decision_gauges(self, x: torch.Tensor) -> dict[str, float]:
        """Per-decision gauges: the dense-network energy model of the agent network."""
        return {"energy_per_decision_j": dense_energy_j(dense_macs(self.agent))}

    def _schedule(self) -> tuple[int, int]:
        """``(epsilon anneal in environment steps, units between target copies)`` of this run.

        ``schedule = "budget"`` scales the settings (PyMARL's run's values) by their share of
        :data:`PYMARL_T_MAX` (the target interval by its share of PyMARL's episodes, one update
        each), floored at one episode; ``literal`` takes them as written.
        """
        hp, t = self.hp, self.config.train
        anneal, every = hp.epsilon_anneal_steps, hp.target_update_every
        if hp.schedule == "literal":
            return anneal or self.total_steps, every
        span = max(1, round(self.total_steps * anneal / PYMARL_T_MAX)) if anneal else 0
        share = every * PYMARL_EPISODE_STEPS / PYMARL_T_MAX
        if self._target_unit() == "episodes":
            total, floor = t.episodes, 1
        else:
            total = self.total_steps * t.updates_per_step
            floor = max(1, self.config.env.max_cycles * t.updates_per_step)
        return span or self.total_steps, max(floor, round(share * total))

    # -- execution (decentralised) ----------------------------------------------------------
    @property
    def epsilon(self) -> float:
        """Exploration rate: linear over :attr:`epsilon_span` environment steps."""
        t = self.config.train
        frac = min(1.0, self.n_steps / self.epsilon_span)
        return linear_schedule(t.epsilon_start, t.epsilon_end, frac)

    def act(self, obs: np.ndarray, *, explore: bool) -> ActResult:
        """Greedy on each agent's own Q_i (epsilon-greedy in training)."""
        x = agent_inputs(obs, self.n)
        with torch.no_grad():
            q = self.agent_q(self.agent, x, train=False).numpy()
        actions = q.argmax(axis=1).astype(np.int64)
        k = self.spec.n_actions
        eps = self.epsilon if explore else 0.0
        if explore:
            rand = self.rng.random(self.n) < eps
            actions = np.where(rand, self.rng.integers(0, k, self.n), actions)
        probs = np.full((self.n, k), eps / k)
        probs[np.arange(self.n), q.argmax(axis=1)] += 1.0 - eps
        return ActResult(actions, probs, trace={"q_values": q}, gauges=self.decision_gauges(x))

    def action_scores(self, obs: torch.Tensor) -> torch.Tensor:
        """Each agent's Q_i over its actions (what :meth:`act` takes the argmax of)."""
        return self.agent_q(self.agent, agent_inputs(obs, self.n), train=False)

    # -- learning (centralised) ---------------------------------------------------------------
    def observe(self, tr: Transition) -> dict[str, float]:
        """Store the joint step, then ``updates_per_step`` minibatch updates."""
        self.replay.add(tr)
        self.n_steps += 1
        losses: dict[str, float] = {}
        for _ in range(self.config.train.updates_per_step):
            losses = self.update() or losses
        return losses

    def observe_vetoed(self, tr: Transition, vetoed: np.ndarray) -> dict[str, float]:
        """Store the penalised proposal as a joint step of its own (Alshiekh et al. 2018).

        No extra update and no step counted: exploration and target schedules stay the
        unshielded learner's; the replay holds both the executed and the proposed joint action.
        """
        self.replay.add(tr)
        return {}

    def _q(self, net: torch.nn.Module, obs: torch.Tensor, *, train: bool) -> torch.Tensor:
        b = obs.shape[0]
        x = agent_inputs(obs, self.n).reshape(b * self.n, self.n_in)
        return self.agent_q(net, x, train=train).reshape(b, self.n, -1)

    def update(self) -> dict[str, float]:
        """One TD step of Q_tot on a replay minibatch ({} until the replay holds a batch)."""
        t = self.config.train
        if self.replay.size < t.batch_size:
            return {}
        b = self.replay.sample(self.rng, t.batch_size)
        q = self._q(self.agent, b["obs"], train=True)
        q_taken = q.gather(2, b["actions"][..., None])[..., 0] * b["alive"]
        with torch.no_grad():
            q_next_target = self._q(self.target_agent, b["next_obs"], train=False)
            if self.hp.double_q:
                a_next = self._q(self.agent, b["next_obs"], train=False).argmax(2, keepdim=True)
            else:
                a_next = q_next_target.argmax(2, keepdim=True)
            q_next = q_next_target.gather(2, a_next)[..., 0] * (1.0 - b["terminated"])
            next_tot = self.target_mixer(q_next, b["next_state"])
            team_r = (b["rewards"] * b["alive"]).sum(1)
            done = b["terminated"].min(1).values  # every agent crashed: the episode is over
            target = team_r + t.gamma * (1.0 - done) * next_tot
        q_tot = self.mixer(q_taken, b["state"])
        td = torch.mean((q_tot - target) ** 2)
        loss = td + self.extra_loss()
        self.opt.zero_grad()
        loss.backward()
        norm = grad_norm_clip(self.params, self.hp.grad_clip)
        self.opt.step()
        self.n_updates += 1
        if self._target_unit() == "updates" and self.n_updates % self.target_interval == 0:
            self._copy_targets()
        return {
            "loss": float(loss.detach()),
            "td_loss": float(td.detach()),
            "q_tot_mean": float(q_tot.detach().mean()),
            "grad_norm": norm,
        }

    def _target_unit(self) -> str:
        return self.hp.target_update_unit

    def _copy_targets(self) -> None:
        hard_update(self.target_agent, self.agent)
        hard_update(self.target_mixer, self.mixer)

    def end_episode(self, episode_metrics: dict[str, float]) -> dict[str, float]:
        """Count the episode (targets copied here in PyMARL's episode unit); log epsilon."""
        self.n_episodes += 1
        if self._target_unit() == "episodes" and self.n_episodes % self.target_interval == 0:
            self._copy_targets()
        return {"epsilon": self.epsilon}

    # -- checkpoints -----------------------------------------------------------------------
    def _torch_state(self) -> TorchState:
        return TorchState(
            {
                "agent": self.agent,
                "target_agent": self.target_agent,
                "mixer": self.mixer,
                "target_mixer": self.target_mixer,
            },
            {"opt": self.opt},
        )

    def checkpoint(self) -> Checkpoint:
        """Networks, targets, optimiser moments, replay and the RNG state."""
        return save_learner(self, self._torch_state(), COUNTERS, self.replay)

    def restore(self, ckpt: Checkpoint) -> None:
        """Inverse of :meth:`checkpoint`."""
        load_learner(self, ckpt, self._torch_state(), COUNTERS, self.replay)


class SumMixer(torch.nn.Module):
    """VDN's mixer: ``Q_tot = sum_i Q_i`` (the state is ignored)."""

    def forward(self, qs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """``[B, n] -> [B]``."""
        return qs.sum(dim=1)
