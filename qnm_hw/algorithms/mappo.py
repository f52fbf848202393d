"""MAPPO: PPO with a shared actor and a centralised value function (Yu et al. 2022).

Per agent i, from its own observation only (decentralised execution)::

    pi(a_i | o_i, id_i)        shared actor MLP, softmax over 9 actions
    V(s, id_i)                 centralised critic MLP on the global ``state()`` + the agent's id

One update per training episode (on-policy: the rollout is the episode, all agents' steps in one
batch, ``epochs`` passes of ``minibatches`` minibatches):

* GAE(gamma, lambda) per agent on its own reward r_i, bootstrapping from V(s_T) at the time limit
  (truncation is not termination) and not past a crash; advantages normalised over the batch;
* actor loss: the clipped surrogate ``-E[min(rho A, clip(rho, 1 - eps, 1 + eps) A)]`` minus the
  entropy bonus (:func:`ppo_clip_loss`);
* critic loss: Huber (delta 10) on the clipped value target, max of clipped and unclipped
  (MAPPO's ``use_clipped_value_loss``);
* separate Adam optimisers, gradient-norm clip 10 each.

Hyperparameters (``[algorithms.mappo]``) are Yu et al.'s MPE settings: lr 7e-4, Adam eps 1e-5,
clip 0.2, 10 epochs, 1 minibatch, GAE lambda 0.95, entropy 0.01, hidden 64 (2 layers, ReLU,
orthogonal init), Huber delta 10, grad clip 10. gamma comes from ``[train]`` (shared by every
algorithm; Yu et al. use 0.99). Left out: their recurrent policy, value normalisation
(PopArt/ValueNorm) and feature normalisation; the rewards here are O(1).
Exploration is the policy's own sampling (``[train]``'s epsilon is not used); evaluation acts on
the argmax. The safety cost is a metric only.
"""

from __future__ import annotations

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
    TorchState,
    agent_inputs,
    dense_macs,
    grad_norm_clip,
    load_learner,
    save_learner,
    seeded_torch,
)
from qnm_hw.core.checkpoint import Checkpoint
from qnm_hw.core.config import PosInt, Prob, Section
from qnm_hw.hardware.neuromorphic.energy import dense_energy_j


def ppo_clip_loss(
    logp_new: torch.Tensor, logp_old: torch.Tensor, advantages: torch.Tensor, clip: float
) -> torch.Tensor:
    """PPO's clipped surrogate loss ``-mean(min(rho A, clip(rho, 1-eps, 1+eps) A))``.

    Where the ratio ``rho`` has left ``[1 - eps, 1 + eps]`` in the direction the advantage
    favours, the clipped term is the minimum and constant: its gradient is zero, so one
    rollout cannot push the policy further than the trust region.
    """
    ratio = torch.exp(logp_new - logp_old)
    unclipped = ratio * advantages
    clipped = torch.clamp(ratio, 1.0 - clip, 1.0 + clip) * advantages
    return -torch.min(unclipped, clipped).mean()


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    terminated: np.ndarray,
    gamma: float,
    lam: float,
) -> np.ndarray:
    """Generalised advantage estimates (Schulman et al. 2016), agents on axis 1.

    Args:
        rewards: ``[T, n]``.
        values: ``[T + 1, n]``; row T is V of the state after the last step (the bootstrap).
        terminated: ``[T, n]`` the agent crashed at step t (no bootstrap past it).
        gamma: Discount.
        lam: GAE lambda.
    """
    T = len(rewards)
    adv = np.zeros_like(rewards, dtype=np.float64)
    last = np.zeros(rewards.shape[1])
    for t in reversed(range(T)):
        live = 1.0 - terminated[t]
        delta = rewards[t] + gamma * values[t + 1] * live - values[t]
        last = delta + gamma * lam * live * last
        adv[t] = last
    return adv


class MAPPOConfig(Section):
    """``[algorithms.mappo]``: Yu et al. 2022 (MAPPO), their MPE hyperparameters.

    Attributes:
        lr: Adam learning rate of actor and critic (7e-4).
        adam_eps: Adam epsilon (1e-5).
        hidden: Hidden width of actor and critic MLPs (64).
        clip: PPO ratio clip epsilon (0.2).
        epochs: PPO epochs per rollout (10).
        minibatches: Minibatches per epoch (1).
        gae_lambda: GAE lambda (0.95).
        entropy_coef: Entropy bonus (0.01).
        value_coef: Value-loss weight (1).
        huber_delta: Huber loss delta of the value loss (10).
        grad_clip: Gradient-norm clip (10).
    """

    lr: Annotated[float, Field(gt=0.0, le=10.0)] = 7e-4
    adam_eps: Annotated[float, Field(gt=0.0, le=1.0)] = 1e-5
    hidden: PosInt = 64
    clip: Annotated[float, Field(gt=0.0, le=1.0)] = 0.2
    epochs: PosInt = 10
    minibatches: PosInt = 1
    gae_lambda: Prob = 0.95
    entropy_coef: Annotated[float, Field(ge=0.0, le=10.0)] = 0.01
    value_coef: Annotated[float, Field(ge=0.0, le=100.0)] = 1.0
    huber_delta: Annotated[float, Field(gt=0.0, le=1e6)] = 10.0
    grad_clip: Annotated[float, Field(gt=0.0, le=1e6)] = 10.0


class MAPPO(Algorithm, DifferentiablePolicy):
    """Multi-agent PPO with parameter sharing and a centralised critic."""

    name = "mappo"
    seed_stream = 13
    Config = MAPPOConfig

    def __init__(self, config: Any, spec: EnvSpec) -> None:
        super().__init__(config, spec)
        hp = self.hp
        self.n = spec.n_agents
        seed = self.stream_seed()
        self.rng = np.random.default_rng(seed)
        with seeded_torch(seed):
            self.actor = MLP(spec.obs_dim + self.n, spec.n_actions, (hp.hidden, hp.hidden), 0.01)
            self.critic = MLP(spec.state_dim + self.n, 1, (hp.hidden, hp.hidden), 1.0)
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), lr=hp.lr, eps=hp.adam_eps)
        self.opt_critic = torch.optim.Adam(self.critic.parameters(), lr=hp.lr, eps=hp.adam_eps)
        self.energy_j = dense_energy_j(dense_macs(self.actor))
        self.n_updates = 0
        self._rollout: dict[str, list[np.ndarray]] = {}
        self._logp = np.zeros(self.n)
        self._logp_proposed = np.zeros(self.n)
        self._probs = np.full((self.n, spec.n_actions), 1.0 / spec.n_actions)

    # -- execution (decentralised) ----------------------------------------------------------
    def _policy(self, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            logits = self.actor(agent_inputs(obs, self.n))
        return torch.softmax(logits.double(), dim=-1).numpy()

    def act(self, obs: np.ndarray, *, explore: bool) -> ActResult:
        """Sample from the policy in training, its argmax in evaluation."""
        probs = self._policy(obs)
        if explore:  # inverse-CDF sampling, one uniform per agent, from the checkpointed RNG
            u = self.rng.random(self.n)[:, None]
            actions = np.minimum((probs.cumsum(axis=1) < u).sum(axis=1), probs.shape[1] - 1)
        else:
            actions = probs.argmax(axis=1)
        actions = actions.astype(np.int64)
        self._logp = np.log(np.maximum(probs[np.arange(self.n), actions], 1e-300))
        self._logp_proposed, self._probs = self._logp.copy(), probs
        return ActResult(actions, probs, gauges={"energy_per_decision_j": self.energy_j})

    def action_scores(self, obs: torch.Tensor) -> torch.Tensor:
        """The actor's logits (evaluation acts on their argmax)."""
        return self.actor(agent_inputs(obs, self.n))

    def on_shielded(self, executed: np.ndarray, vetoed: np.ndarray) -> None:
        """The rollout records the executed actions' log-probabilities under the policy.

        The proposals' stay in ``_logp_proposed``: they were the policy's own samples, so the
        penalised proposal rows of the PPO batch (:meth:`observe_vetoed`) have a true ratio.
        """
        self._logp = np.log(np.maximum(self._probs[np.arange(self.n), executed], 1e-300))

    # -- learning (centralised) ---------------------------------------------------------------
    def begin_episode(
        self, obs: np.ndarray, *, explore: bool, episode: int, record: bool = False
    ) -> None:
        """Start an empty rollout."""
        keys = ("obs", "state", "actions", "logp", "rewards", "alive", "terminated")
        self._rollout = {k: [] for k in (*keys, "proposed", "logp_proposed", "penalty")}

    def observe(self, tr: Transition) -> dict[str, float]:
        """Append the step to the episode's rollout (learning happens in :meth:`end_episode`)."""
        r = self._rollout
        r["obs"].append(tr.obs)
        r["state"].append(tr.state)
        r["actions"].append(tr.actions)
        r["logp"].append(self._logp.copy())
        r["rewards"].append(tr.rewards)
        r["alive"].append(tr.alive)
        r["terminated"].append(tr.terminated)
        r["proposed"].append(np.asarray(tr.actions).copy())
        r["logp_proposed"].append(self._logp_proposed.copy())
        r["penalty"].append(np.zeros(self.n))
        self._last_state = tr.next_state
        return {}

    def observe_vetoed(self, tr: Transition, vetoed: np.ndarray) -> dict[str, float]:
        """Mark the last step's vetoed proposals: PPO rows of their own, advantage less the penalty.

        The penalty is the executed step's reward minus ``tr``'s (the shield's
        ``shield_penalty`` where vetoed); :meth:`end_episode` adds, for every vetoed agent-step,
        the row (o, proposal, log pi_old(proposal)) with the executed row's GAE advantage minus
        the penalty, so the clipped surrogate lowers the proposal's probability by at most the
        trust region per rollout.
        """
        r = self._rollout
        r["proposed"][-1] = np.asarray(tr.actions).copy()
        r["penalty"][-1] = np.where(vetoed, r["rewards"][-1] - np.asarray(tr.rewards), 0.0)
        return {}

    def _values(self, states: np.ndarray) -> torch.Tensor:
        """V(s, id) for states ``[T, S]`` -> ``[T, n]``."""
        s = torch.as_tensor(states, dtype=torch.float32)
        x = torch.cat(
            [s[:, None, :].expand(-1, self.n, -1), torch.eye(self.n).expand(len(s), -1, -1)], -1
        )
        return self.critic(x)[..., 0]

    def _batch(self, stack: dict[str, np.ndarray], adv: np.ndarray) -> dict[str, Any]:
        """The PPO batch: every alive agent-step, then the penalised vetoed proposals.

        Advantages are normalised by the executed rows' mean and SD; the first ``n_exec`` rows
        are also the critic's.
        """
        d = self.spec.obs_dim + self.n
        mask = stack["alive"].reshape(-1)
        penalty = stack["penalty"].reshape(-1)
        prop = mask & (penalty > 0)
        obs_all = agent_inputs(stack["obs"], self.n).reshape(-1, d)
        adv_flat = adv.reshape(-1)
        adv_exec = torch.as_tensor(adv_flat[mask], dtype=torch.float32)
        adv_prop = torch.as_tensor(adv_flat[prop] - penalty[prop], dtype=torch.float32)
        mean, sd = adv_exec.mean(), adv_exec.std(unbiased=False) + 1e-8

        def rows(key: str, dtype: Any = None) -> torch.Tensor:
            return torch.as_tensor(stack[key].reshape(-1)[mask], dtype=dtype)

        return {
            "mask": torch.from_numpy(mask),
            "n_exec": int(mask.sum()),
            "obs": torch.cat([obs_all[mask], obs_all[prop]]),
            "actions": torch.cat(
                [rows("actions"), torch.as_tensor(stack["proposed"].reshape(-1)[prop])]
            ),
            "logp_old": torch.cat(
                [
                    rows("logp", torch.float32),
                    torch.as_tensor(stack["logp_proposed"].reshape(-1)[prop], dtype=torch.float32),
                ]
            ),
            "adv": torch.cat([(adv_exec - mean) / sd, (adv_prop - mean) / sd]),
            "vetoed_rows": int(prop.sum()),
        }

    def end_episode(self, episode_metrics: dict[str, float]) -> dict[str, float]:
        """PPO epochs on the episode's rollout."""
        r, hp, gamma = self._rollout, self.hp, self.config.train.gamma
        if not r.get("obs"):
            return {}
        stack = {k: np.stack(v) for k, v in r.items()}
        states = np.concatenate([stack["state"], self._last_state[None]])
        with torch.no_grad():
            values = self._values(states).double().numpy()  # [T + 1, n]
        adv = gae(stack["rewards"], values, stack["terminated"].astype(float), gamma, hp.gae_lambda)
        b = self._batch(stack, adv)
        b["state"] = torch.as_tensor(stack["state"], dtype=torch.float32)
        b["ret"] = torch.as_tensor((adv + values[:-1]).reshape(-1)[b["mask"]], dtype=torch.float32)
        b["v_old"] = torch.as_tensor(values[:-1].reshape(-1)[b["mask"]], dtype=torch.float32)
        logs: dict[str, list[float]] = {"policy_loss": [], "value_loss": [], "entropy": []}
        clip_frac: list[float] = []
        for _ in range(hp.epochs):
            order = torch.from_numpy(self.rng.permutation(len(b["actions"])))
            for idx in torch.tensor_split(order, hp.minibatches):
                policy_loss, entropy, frac = self._actor_step(b, idx)
                value_loss = self._critic_step(b, idx[idx < b["n_exec"]])
                self.n_updates += 1
                clip_frac.append(frac)
                logs["policy_loss"].append(policy_loss)
                logs["value_loss"].append(value_loss)
                logs["entropy"].append(entropy)
        self._rollout = {}
        out = {f"ppo_{k}": float(np.mean(v)) for k, v in logs.items()}
        out["ppo_clip_fraction"] = float(np.mean(clip_frac))
        if b["vetoed_rows"]:
            out["ppo_vetoed_rows"] = float(b["vetoed_rows"])
        return out

    def _actor_step(self, b: dict[str, Any], idx: torch.Tensor) -> tuple[float, float, float]:
        """One clipped-surrogate step on rows ``idx``: (policy loss, entropy, clip fraction)."""
        hp = self.hp
        dist = torch.distributions.Categorical(logits=self.actor(b["obs"][idx]))
        logp = dist.log_prob(b["actions"][idx])
        entropy = dist.entropy().mean()
        policy_loss = ppo_clip_loss(logp, b["logp_old"][idx], b["adv"][idx], hp.clip)
        self.opt_actor.zero_grad()
        (policy_loss - hp.entropy_coef * entropy).backward()
        grad_norm_clip(self.actor.parameters(), hp.grad_clip)
        self.opt_actor.step()
        ratio = torch.exp(logp.detach() - b["logp_old"][idx])
        frac = float(((ratio - 1).abs() > hp.clip).float().mean())
        return float(policy_loss.detach()), float(entropy.detach()), frac

    def _critic_step(self, b: dict[str, Any], idx: torch.Tensor) -> float:
        """One clipped Huber value step on the executed rows ``idx``."""
        hp = self.hp
        v = self._values(b["state"]).reshape(-1)[b["mask"]][idx]
        v_old, ret = b["v_old"][idx], b["ret"][idx]
        v_clip = v_old + torch.clamp(v - v_old, -hp.clip, hp.clip)
        huber = torch.nn.functional.huber_loss
        value_loss = torch.max(
            huber(v, ret, delta=hp.huber_delta, reduction="none"),
            huber(v_clip, ret, delta=hp.huber_delta, reduction="none"),
        ).mean()
        self.opt_critic.zero_grad()
        (hp.value_coef * value_loss).backward()
        grad_norm_clip(self.critic.parameters(), hp.grad_clip)
        self.opt_critic.step()
        return float(value_loss.detach())

    # -- checkpoints -----------------------------------------------------------------------
    def _torch_state(self) -> TorchState:
        return TorchState(
            {"actor": self.actor, "critic": self.critic},
            {"actor": self.opt_actor, "critic": self.opt_critic},
        )

    def checkpoint(self) -> Checkpoint:
        """Actor, critic, both Adam states and the RNG (taken between episodes: no rollout)."""
        return save_learner(self, self._torch_state(), ("n_updates",), None)

    def restore(self, ckpt: Checkpoint) -> None:
        """Inverse of :meth:`checkpoint`."""
        load_learner(self, ckpt, self._torch_state(), ("n_updates",), None)
