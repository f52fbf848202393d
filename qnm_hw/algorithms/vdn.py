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
    SeedBatched,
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
from qnm_hw.core.lockstep import Member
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


class VDN(Algorithm, DifferentiablePolicy, SeedBatched):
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
        self._seed_batch: Member | None = None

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
        """One TD step of Q_tot on a replay minibatch ({} until the replay holds a batch).

        In a seed batch (:meth:`join_seed_batch`) the step is taken together with the other
        seeds' (:meth:`stacked_update`), to the same bits.
        """
        if self.replay.size < self.config.train.batch_size:
            return {}
        if self._seed_batch is not None:
            return self._seed_batch.call(self.seed_batch_key(), type(self).stacked_update, self)
        return self._update_alone()

    def _update_alone(self) -> dict[str, float]:
        """:meth:`update` of this seed alone (the replay holds a batch)."""
        b = self.replay.sample(self.rng, self.config.train.batch_size)
        q = self._q(self.agent, b["obs"], train=True)
        with torch.no_grad():
            q_next_target = self._q(self.target_agent, b["next_obs"], train=False)
            q_next_online = (
                self._q(self.agent, b["next_obs"], train=False) if self.hp.double_q else None
            )
        loss, stats = self._loss(b, q, q_next_target, q_next_online)
        self.opt.zero_grad()
        loss.backward()
        return self._step(loss, stats)

    def _loss(
        self,
        b: dict[str, torch.Tensor],
        q: torch.Tensor,
        q_next_target: torch.Tensor,
        q_next_online: torch.Tensor | None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The loss of minibatch ``b`` from the agent network's Q-values ``[B, n, actions]``.

        ``q``: the online network on ``obs`` (with its graph); ``q_next_target`` and
        ``q_next_online`` (double-Q only): the target and online networks on ``next_obs``.
        """
        t = self.config.train
        q_taken = q.gather(2, b["actions"][..., None])[..., 0] * b["alive"]
        with torch.no_grad():
            chooser = q_next_target if q_next_online is None else q_next_online
            a_next = chooser.argmax(2, keepdim=True)
            q_next = q_next_target.gather(2, a_next)[..., 0] * (1.0 - b["terminated"])
            next_tot = self.target_mixer(q_next, b["next_state"])
            team_r = (b["rewards"] * b["alive"]).sum(1)
            done = b["terminated"].min(1).values  # every agent crashed: the episode is over
            target = team_r + t.gamma * (1.0 - done) * next_tot
        q_tot = self.mixer(q_taken, b["state"])
        td = torch.mean((q_tot - target) ** 2)
        return td + self.extra_loss(), {"td": td, "q_tot": q_tot}

    def _step(self, loss: torch.Tensor, stats: dict[str, torch.Tensor]) -> dict[str, float]:
        """After the backward pass: clip, the optimiser's step, the target schedule; the log."""
        norm = grad_norm_clip(self.params, self.hp.grad_clip)
        self.opt.step()
        self.n_updates += 1
        if self._target_unit() == "updates" and self.n_updates % self.target_interval == 0:
            self._copy_targets()
        return {
            "loss": float(loss.detach()),
            "td_loss": float(stats["td"].detach()),
            "q_tot_mean": float(stats["q_tot"].detach().mean()),
            "grad_norm": norm,
        }

    # -- seed batches (qnm-hw compare --seed-batch) ----------------------------------------
    def join_seed_batch(self, member: Member) -> None:
        """Take every learning update together with the other seeds of ``member``'s batch."""
        self._seed_batch = member

    def seed_batch_key(self) -> tuple[Any, ...]:
        """What seeds must share to be updated together: the class and the network shapes."""
        return (type(self), self.n, self.n_in, self.spec.n_actions)

    @classmethod
    def stacked_update(cls, algos: list[VDN]) -> list[dict[str, float]]:
        """:meth:`update` of several seeds of one row at once, each to the bits of its own.

        Each seed samples its own minibatch from its own generator; the agent network's three
        passes run once for all seeds (:meth:`stacked_agent_q`); losses, mixers and optimiser
        steps are each seed's own; one backward pass reaches every seed's parameters. A group
        of one seed (the others evaluating, or finished) takes the solo update: the same bits,
        without the stacking's cost.
        """
        if len(algos) == 1:
            return [algos[0]._update_alone()]
        batches = [a.replay.sample(a.rng, a.config.train.batch_size) for a in algos]
        obs, nxt = [b["obs"] for b in batches], [b["next_obs"] for b in batches]
        q = cls._stacked_q(algos, "agent", obs, train=True)
        with torch.no_grad():
            q_next_target = cls._stacked_q(algos, "target_agent", nxt, train=False)
            double = algos[0].hp.double_q
            q_next_online = (
                cls._stacked_q(algos, "agent", nxt, train=False) if double else [None] * len(algos)
            )
        losses, stats = [], []
        for i, a in enumerate(algos):
            loss, st = a._loss(batches[i], q[i], q_next_target[i], q_next_online[i])
            losses.append(loss)
            stats.append(st)
        for a in algos:
            a.opt.zero_grad()
        torch.autograd.backward(losses)
        return [a._step(loss, st) for a, loss, st in zip(algos, losses, stats, strict=True)]

    @classmethod
    def _stacked_q(
        cls, algos: list[VDN], net: str, obs: list[torch.Tensor], *, train: bool
    ) -> list[torch.Tensor]:
        """:meth:`_q` of every seed's network ``net`` (``agent``, ``target_agent``) at once."""
        n, n_in = algos[0].n, algos[0].n_in
        xs = [agent_inputs(o, n).reshape(o.shape[0] * n, n_in) for o in obs]
        qs = cls.stacked_agent_q(algos, [getattr(a, net) for a in algos], xs, train=train)
        return [q.reshape(o.shape[0], n, -1) for q, o in zip(qs, obs, strict=True)]

    @classmethod
    def stacked_agent_q(
        cls,
        algos: list[VDN],
        nets: list[torch.nn.Module],
        xs: list[torch.Tensor],
        *,
        train: bool,
    ) -> list[torch.Tensor]:
        """:meth:`agent_q` of each seed's network on its inputs, all seeds in one pass.

        VDN's MLP: each layer one batched matmul over the seeds (:func:`stacked_mlp`).
        """
        return stacked_mlp(nets, torch.stack(xs))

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


class _StackedLinear(torch.autograd.Function):
    """``x[s] @ w[s].T + b[s]`` for every seed, with the backward a ``Linear`` takes on each.

    Forward: one ``baddbmm`` (on each slice the ``addmm`` of ``Linear``). Backward: the
    products autograd forms for ``Linear``'s ``addmm`` (``grad @ w`` for the input,
    ``grad.T @ x`` for the weight, the batch sum for the bias), batched; autograd's own
    ``bmm`` backward forms ``x.T @ grad`` for the weight instead, which rounds differently
    for some shapes (measured: VDN's 64 -> 9 output layer).
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:  # noqa: D102
        ctx.save_for_backward(x, w)
        return torch.baddbmm(b[:, None, :], x, w.mT)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:  # noqa: D102
        x, w = ctx.saved_tensors
        grad_x = grad.bmm(w) if ctx.needs_input_grad[0] else None
        return grad_x, grad.mT.bmm(x), grad.sum(1)


def stacked_linear(layers: list[torch.nn.Linear], x: torch.Tensor) -> torch.Tensor:
    """``layers[s](x[s])`` for every seed ``s``, one batched matmul: ``[S, B, in] -> [S, B, out]``.

    Each seed's rows, and the gradients reaching its layer, are bit for bit those of its own
    layer (:class:`_StackedLinear`).
    """
    w = torch.stack([m.weight for m in layers])
    bias = torch.stack([m.bias for m in layers])
    return _StackedLinear.apply(x, w, bias)


def stacked_mlp(nets: list[torch.nn.Module], x: torch.Tensor) -> list[torch.Tensor]:
    """Each seed's :class:`MLP` on its slice of ``x [S, B, in]``, all seeds at once."""
    h = x
    for layers in zip(*(n.net for n in nets), strict=True):
        h = (
            stacked_linear(list(layers), h)
            if isinstance(layers[0], torch.nn.Linear)
            else layers[0](h)
        )
    return list(h.unbind(0))
