"""MADDPG: centralised critics, decentralised actors (Lowe et al. 2017), discrete actions.

Per agent i (parameter sharing with the one-hot id, so one actor and one critic serve all)::

    actor   mu(o_i, id_i)              -> logits over the 9 actions
    critic  Q(s, a_1 .. a_n, id_i)     -> agent i's action value, on the global ``state()`` and
                                          everyone's one-hot actions (centralised critic)

Discrete actions go through the Gumbel-softmax with the straight-through estimator
(:func:`gumbel_softmax_st`, Jang et al. 2017): the forward pass is the one-hot sample the critic
sees, the backward pass the gradient of the soft sample, so the deterministic-policy gradient
of DDPG reaches the logits. Lowe et al.'s own discrete-action code uses the same estimator.

Learning, per replay minibatch of joint steps (each agent's own reward r_i):

* critic: ``(Q(s, a, i) - (r_i + gamma (1 - terminated_i) Q^-(s', a', i)))^2`` with
  ``a'_j`` sampled from the target actor (hard Gumbel samples);
* actor: ``-Q(s, a_1 .. mu_i(o_i) .. a_n, i)``, agent i's action replaced by its current
  straight-through sample and the others' taken from the replay (Lowe et al., eq. 6), plus
  ``1e-3 * mean(logits^2)`` (their code's regulariser);
* Polyak target updates with tau 0.01.

Hyperparameters (``[algorithms.maddpg]``, from Lowe et al.'s paper and code): Adam lr 0.01 for
actor and critic, tau 0.01, 2x64 ReLU MLPs, Gumbel temperature 1, gradient clip 0.5, minibatch
1024 and one update every 100 environment steps (their ``train.py``: ``batch_size`` 1024,
``t % 100 == 0``); issue 33: at ``[train]``'s batch 32 and an update every step it scored below
random. From ``[train]``: gamma (Lowe et al. 0.95) and ``updates_per_step``, here the updates
made at each update step (1, theirs). Exploration is the Gumbel sampling of the policy;
evaluation acts on the argmax of the logits. The safety cost is a metric only.

Deviations from the source, each with its reason:

* learning starts once the replay holds one minibatch; theirs waits for ``batch_size *
  max_episode_len`` steps (25,600), more than the paper preset's whole run (10,000);
* parameter sharing with the one-hot id (one actor, one critic) instead of a network per agent:
  the agents are identical and the comparison's other learners share theirs;
* replay capacity 50,000 joint steps (theirs 1e6): five paper-preset runs' worth;
* the critic sees the global ``state()`` rather than the concatenated observations.
"""

from __future__ import annotations

import copy
from typing import Annotated, Any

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
    load_learner,
    save_learner,
    seeded_torch,
    soft_update,
)
from qnm_hw.core.checkpoint import Checkpoint
from qnm_hw.core.config import PosInt, Prob, Section
from qnm_hw.hardware.neuromorphic.energy import dense_energy_j


def gumbel_noise(rng: np.random.Generator, shape: tuple[int, ...]) -> torch.Tensor:
    """Standard Gumbel samples ``-log(-log U)`` from a numpy generator (checkpointable)."""
    u = np.clip(rng.random(shape), 1e-12, 1.0 - 1e-12)
    return torch.from_numpy(-np.log(-np.log(u))).float()


def gumbel_softmax_st(
    logits: torch.Tensor, noise: torch.Tensor, temperature: float = 1.0
) -> torch.Tensor:
    """Straight-through Gumbel-softmax: one-hot forward, soft-sample gradient backward.

    Args:
        logits: ``[..., k]``.
        noise: Gumbel noise of the same shape (:func:`gumbel_noise`).
        temperature: Softmax temperature of the soft sample.

    Returns:
        ``y_hard - y_soft.detach() + y_soft``: equal to the one-hot of
        ``argmax(logits + noise)``, with the gradient of ``softmax((logits + noise) / T)``.
    """
    y_soft = torch.softmax((logits + noise) / temperature, dim=-1)
    y_hard = torch.nn.functional.one_hot(y_soft.argmax(-1), logits.shape[-1]).to(y_soft.dtype)
    return y_hard - y_soft.detach() + y_soft


class MADDPGConfig(Section):
    """``[algorithms.maddpg]``: MADDPG (Lowe et al. 2017; hyperparameters of their ``maddpg`` code).

    Attributes:
        actor_lr: Adam learning rate of the actor (0.01).
        critic_lr: Adam learning rate of the critic (0.01).
        hidden: Hidden width of actor and critic MLPs (64).
        tau: Polyak rate of the target networks (0.01).
        gumbel_temperature: Gumbel-softmax temperature (1.0).
        actor_reg: Weight of the squared-logit regulariser on the actor (1e-3).
        grad_clip: Gradient-norm clip (0.5).
        buffer_size: Replay capacity in joint steps (Lowe et al.: 1e6).
        batch_size: Minibatch of joint steps per update (1024; not ``[train]``'s).
        update_every: Environment steps between updates (100).
    """

    actor_lr: Annotated[float, Field(gt=0.0, le=10.0)] = 1e-2
    critic_lr: Annotated[float, Field(gt=0.0, le=10.0)] = 1e-2
    hidden: PosInt = 64
    tau: Prob = 0.01
    gumbel_temperature: Annotated[float, Field(gt=0.0, le=100.0)] = 1.0
    actor_reg: Annotated[float, Field(ge=0.0, le=100.0)] = 1e-3
    grad_clip: Annotated[float, Field(gt=0.0, le=1e6)] = 0.5
    buffer_size: PosInt = 50_000
    batch_size: PosInt = 1024
    update_every: PosInt = 100


class MADDPG(Algorithm, DifferentiablePolicy):
    """Multi-agent DDPG with a centralised critic and Gumbel-softmax actors."""

    name = "maddpg"
    seed_stream = 17
    Config = MADDPGConfig

    def __init__(self, config: Any, spec: EnvSpec) -> None:
        super().__init__(config, spec)
        hp = self.hp
        self.n, self.k = spec.n_agents, spec.n_actions
        seed = self.stream_seed()
        self.rng = np.random.default_rng(seed)
        h = (hp.hidden, hp.hidden)
        with seeded_torch(seed):
            self.actor = MLP(spec.obs_dim + self.n, self.k, h)
            self.critic = MLP(spec.state_dim + self.n * self.k + self.n, 1, h)
        self.target_actor = copy.deepcopy(self.actor)
        self.target_critic = copy.deepcopy(self.critic)
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), lr=hp.actor_lr)
        self.opt_critic = torch.optim.Adam(self.critic.parameters(), lr=hp.critic_lr)
        self.replay = JointReplay(hp.buffer_size, self.n, spec.obs_dim, spec.state_dim)
        self.energy_j = dense_energy_j(dense_macs(self.actor))
        self.n_updates = 0
        self.n_steps = 0

    # -- execution (decentralised) ----------------------------------------------------------
    def act(self, obs: np.ndarray, *, explore: bool) -> ActResult:
        """A hard Gumbel sample of the policy in training, its argmax in evaluation."""
        with torch.no_grad():
            logits = self.actor(agent_inputs(obs, self.n))
            if explore:
                logits_noisy = logits + gumbel_noise(self.rng, tuple(logits.shape))
                actions = logits_noisy.argmax(-1)
            else:
                actions = logits.argmax(-1)
            # argmax(logits + Gumbel) is distributed as softmax(logits): the policy's distribution.
            probs = torch.softmax(logits.double(), -1).numpy()
        return ActResult(
            actions.numpy().astype(np.int64), probs, gauges={"energy_per_decision_j": self.energy_j}
        )

    def action_scores(self, obs: torch.Tensor) -> torch.Tensor:
        """The actor's logits (evaluation acts on their argmax)."""
        return self.actor(agent_inputs(obs, self.n))

    # -- learning (centralised) ---------------------------------------------------------------
    def _critic(
        self, net: torch.nn.Module, state: torch.Tensor, joint: torch.Tensor
    ) -> torch.Tensor:
        """Q(s, joint_i, id_i) -> ``[B, n]``; ``joint`` is ``[B, n, n*k]`` (one per agent i)."""
        b = state.shape[0]
        ids = torch.eye(self.n).expand(b, -1, -1)
        x = torch.cat([state[:, None, :].expand(-1, self.n, -1), joint, ids], dim=-1)
        return net(x)[..., 0]

    def observe(self, tr: Transition) -> dict[str, float]:
        """Store the joint step; every ``update_every``-th step, ``updates_per_step`` updates."""
        self.replay.add(tr)
        self.n_steps += 1
        losses: dict[str, float] = {}
        if self.n_steps % self.hp.update_every == 0:
            for _ in range(self.config.train.updates_per_step):
                losses = self.update() or losses
        return losses

    def observe_vetoed(self, tr: Transition, vetoed: np.ndarray) -> dict[str, float]:
        """Store the penalised proposal as a joint step of its own (no extra update)."""
        self.replay.add(tr)
        return {}

    def update(self) -> dict[str, float]:
        """One critic and one actor step on a replay minibatch ({} until it holds a batch)."""
        t, hp, n, k = self.config.train, self.hp, self.n, self.k
        if self.replay.size < hp.batch_size:
            return {}
        b = self.replay.sample(self.rng, hp.batch_size)
        bs = hp.batch_size
        alive, live_next = b["alive"], 1.0 - b["terminated"]
        taken = torch.nn.functional.one_hot(b["actions"], k).float() * alive[..., None]
        # Critic: TD target from the target actor's (hard Gumbel) actions.
        with torch.no_grad():
            next_logits = self.target_actor(agent_inputs(b["next_obs"], n))
            a_next = (
                gumbel_softmax_st(
                    next_logits, gumbel_noise(self.rng, (bs, n, k)), hp.gumbel_temperature
                )
                * live_next[..., None]
            )
            joint_next = a_next.reshape(bs, 1, n * k).expand(-1, n, -1)
            y = b["rewards"] + t.gamma * live_next * self._critic(
                self.target_critic, b["next_state"], joint_next
            )
        joint = taken.reshape(bs, 1, n * k).expand(-1, n, -1)
        q = self._critic(self.critic, b["state"], joint)
        critic_loss = (((q - y) ** 2) * alive).sum() / alive.sum().clamp(min=1.0)
        self.opt_critic.zero_grad()
        critic_loss.backward()
        grad_norm_clip(self.critic.parameters(), hp.grad_clip)
        self.opt_critic.step()
        # Actor: agent i's action replaced by its straight-through sample, the others' from replay.
        logits = self.actor(agent_inputs(b["obs"], n))
        a_st = gumbel_softmax_st(logits, gumbel_noise(self.rng, (bs, n, k)), hp.gumbel_temperature)
        own = torch.eye(n)[None, :, :, None]  # [1, i, j, 1]: 1 where j == i
        joint_pi = own * a_st[:, None, :, :] + (1.0 - own) * taken[:, None, :, :]
        q_pi = self._critic(self.critic, b["state"], joint_pi.reshape(bs, n, n * k))
        actor_loss = -(q_pi * alive).sum() / alive.sum().clamp(min=1.0)
        actor_loss = actor_loss + hp.actor_reg * (logits**2).mean()
        self.opt_actor.zero_grad()
        actor_loss.backward()
        grad_norm_clip(self.actor.parameters(), hp.grad_clip)
        self.opt_actor.step()
        soft_update(self.target_actor, self.actor, hp.tau)
        soft_update(self.target_critic, self.critic, hp.tau)
        self.n_updates += 1
        return {
            "critic_loss": float(critic_loss.detach()),
            "actor_loss": float(actor_loss.detach()),
            "q_mean": float(q.detach().mean()),
        }

    # -- checkpoints -----------------------------------------------------------------------
    def _torch_state(self) -> TorchState:
        return TorchState(
            {
                "actor": self.actor,
                "critic": self.critic,
                "target_actor": self.target_actor,
                "target_critic": self.target_critic,
            },
            {"actor": self.opt_actor, "critic": self.opt_critic},
        )

    def checkpoint(self) -> Checkpoint:
        """Networks, targets, optimiser moments, replay and the RNG state."""
        return save_learner(self, self._torch_state(), ("n_updates", "n_steps"), self.replay)

    def restore(self, ckpt: Checkpoint) -> None:
        """Inverse of :meth:`checkpoint`."""
        load_learner(self, ckpt, self._torch_state(), ("n_updates", "n_steps"), self.replay)
