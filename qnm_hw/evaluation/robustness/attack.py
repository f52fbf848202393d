"""Bounded worst-case observations against a policy's own decision (FGSM / PGD, black-box).

The threat model: an adversary changes each agent's observation within an L-infinity ball of
radius ``radius`` (per element: epsilon times the element's range, 0 where it may not act)
inside the observation bounds, and wants the agent to drop the decision it takes on the true
observation. Its objective, which it lowers, is the policy's own value of that decision: the
log-softmax of its score, ``log softmax(s(o'))[a*]`` with ``a* = argmax s(o)`` (the
policy's probability of ``a*`` for a softmax policy, the Boltzmann probability of the greedy
action for a Q-network: Huang et al. 2017, "Adversarial attacks on neural network policies").

* :func:`pgd`: projected signed-gradient descent (Madry et al. 2018), step ``2.5 radius /
  steps``, the best iterate kept per agent; one step is FGSM (Goodfellow et al. 2015) taken
  to the ball's edge.
* :func:`random_search`: the same budget for policies without gradients (a rule-based prior):
  random corners of the ball, the best kept per agent (never worse than no change).
* :func:`random_corner`: random noise of the same budget (a random corner), the reference an
  attack must beat.

Scores of different agents depend on their own observation rows only (parameter sharing with
the one-hot id), so each agent's perturbation is chosen on its own row.
"""

from __future__ import annotations

import numpy as np
import torch

from qnm_hw.algorithms.base import DifferentiablePolicy
from qnm_hw.env.sensing import observation_bounds

_LOW, _HIGH = (torch.from_numpy(b) for b in observation_bounds())


def decisions(policy: DifferentiablePolicy, obs: np.ndarray) -> np.ndarray:
    """The policy's decision on ``obs`` ``[n, d]``: the argmax of its scores, ``[n]``."""
    with torch.no_grad():
        return policy.action_scores(torch.from_numpy(obs)).argmax(-1).numpy()


def objective(policy: DifferentiablePolicy, x: torch.Tensor, target: np.ndarray) -> torch.Tensor:
    """``log softmax(scores(x))[target]`` per agent: ``[..., n]`` (what an attack lowers)."""
    logp = torch.log_softmax(policy.action_scores(x).double(), dim=-1)
    idx = torch.from_numpy(target).reshape(*([1] * (x.dim() - 2)), -1, 1)
    return logp.gather(-1, idx.expand(*logp.shape[:-1], 1))[..., 0]


def _project(x: torch.Tensor, x0: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
    return torch.maximum(torch.minimum(x, x0 + r), x0 - r).clamp(_LOW, _HIGH)


def pgd(
    policy: DifferentiablePolicy, obs: np.ndarray, radius: np.ndarray, steps: int
) -> np.ndarray:
    """PGD within the ball (``steps=1``: FGSM to its edge); float32 ``[n, d]``.

    Args:
        policy: A policy whose scores have gradients.
        obs: True observations ``[n, d]``.
        radius: Per-element radius ``[d]`` (0: the element stays).
        steps: Signed-gradient steps.
    """
    x0 = torch.from_numpy(np.asarray(obs, dtype=np.float32))
    r = torch.from_numpy(np.asarray(radius, dtype=np.float32))
    target = decisions(policy, x0.numpy())
    alpha = r * (2.5 / steps) if steps > 1 else r
    best = x0.clone()
    with torch.no_grad():
        best_obj = objective(policy, x0, target)
    x = x0.clone()
    with torch.enable_grad():
        for _ in range(steps):
            x.requires_grad_(True)
            (grad,) = torch.autograd.grad(objective(policy, x, target).sum(), x)
            x = _project(x.detach() - alpha * grad.sign(), x0, r)
            with torch.no_grad():
                obj = objective(policy, x, target)
            better = obj < best_obj
            best[better], best_obj = x[better], torch.where(better, obj, best_obj)
    return best.numpy()


def random_corner(obs: np.ndarray, radius: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random noise of the same budget: ``obs`` moved to a random corner of the ball (clipped)."""
    signs = rng.choice(np.array([-1.0, 1.0], dtype=np.float32), size=np.shape(obs))
    x = torch.from_numpy(np.asarray(obs, dtype=np.float32) + signs * radius.astype(np.float32))
    return x.clamp(_LOW, _HIGH).numpy()


def random_search(
    policy: DifferentiablePolicy,
    obs: np.ndarray,
    radius: np.ndarray,
    queries: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """Black-box: the lowest-objective of ``queries`` random corners per agent, or ``obs``."""
    x0 = np.asarray(obs, dtype=np.float32)
    target = decisions(policy, x0)
    cand = np.stack([random_corner(x0, radius, rng) for _ in range(queries)])  # [q, n, d]
    with torch.no_grad():
        obj = objective(policy, torch.from_numpy(cand), target).numpy()  # [q, n]
        base = objective(policy, torch.from_numpy(x0), target).numpy()  # [n]
    pick = obj.argmin(axis=0)
    agents = np.arange(x0.shape[0])
    better = obj[pick, agents] < base
    return np.where(better[:, None], cand[pick, agents], x0).astype(np.float32)


def attack(
    policy: DifferentiablePolicy,
    obs: np.ndarray,
    radius: np.ndarray,
    *,
    steps: int,
    queries: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """PGD where the policy has gradients, else the black-box search of the same budget."""
    if policy.has_gradients:
        return pgd(policy, obs, radius, steps)
    return random_search(policy, obs, radius, queries, rng)
