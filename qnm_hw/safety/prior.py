"""The interpretable rule-based prior: a potential field over the agent's own observation.

Each motor action gets a score a person can read off:

* a move in direction d is pulled by the target direction and by uncovered cells on that
  side, and pushed back by the proximity of obstacles, no-fly zones and other agents on that
  side (no-fly zones weigh more: they are the hard constraint);
* moving on along an axis where the agent already moves is discouraged at the velocity limit
  and with an obstacle ahead (speeding up there is a velocity violation);
* ``hover`` is the neutral choice; ``evade`` wins when a threat is very close;
  ``land`` only when energy is nearly spent;
* **hard blocks**: never move into an adjacent obstacle or no-fly cell (proximity >= 0.75, the
  next cell with the default sensor radius 3), nor towards another UAV within two cells
  (proximity >= 0.5: two UAVs that both advance one cell would meet in the middle);
* **right of way by lot**: a UAV at rest that would start a move yields (hovers) on steps where
  a hash of its position and the time is odd. Why: two UAVs that are diagonal neighbours and
  both move into the cell between them collide and bounce back to where they were, at rest,
  and a deterministic memoryless rule then repeats the same moves every step; their axis rays
  cannot see each other. At the paper preset (seed 0, 4 evaluation episodes) 4 of 10 agents
  were stuck like that, colliding ~30 times per episode each, and the prior violated more
  often than a random policy. With the lot, each step separates such a pair with probability
  1/2, and the rule stays a pure function of the observation (reproducible, no RNG state).

The **shield** (:func:`qnm_hw.safety.shield.unsafe_actions`, worn by the hybrid and by any
algorithm as ``ALGO+shield``) takes the same hazards as hard constraints,
with the move's speed: the moves whose violation one step ahead the observation already shows
(an obstacle or no-fly voxel within the cells the move covers, another UAV within one more,
repeating a move at the velocity limit, speeding past ``v_safe``: beyond the sensor radius an
obstacle may wait).

It is the prior pi_prior of the hybrid's KL regulariser, the conservative policy the hybrid
fails over to, one vote of the redundant fusion, and a runnable baseline (``--algo prior``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qnm_hw.env.layout import (
    DIRECTION_ACTIONS,
    DIRECTION_AXIS,
    DIRECTION_SIGN,
    N_ACTIONS,
    OBS_LAYOUT,
    check_obs,
)

HOVER, LAND, EVADE = 0, 7, 8
_SIGN, _AXIS = DIRECTION_SIGN, DIRECTION_AXIS
_BLOCKED = -10.0  # below every other score: a blocked move is never the best


@dataclass(frozen=True)
class PriorWeights:
    """Weights of the potential field (documented, so the prior stays interpretable)."""

    target: float = 1.0
    coverage: float = 0.8
    obstacle: float = 3.0
    nofly: float = 5.0
    agent: float = 2.0
    speed: float = 3.0
    altitude: float = 1.0
    evade_threat: float = 0.8
    temperature: float = 1.0
    blocked_proximity: float = 0.75
    blocked_agent_proximity: float = 0.5


def action_scores(obs: np.ndarray, w: PriorWeights = PriorWeights()) -> np.ndarray:
    """Potential-field score of every action, [n, 9] (higher is better)."""
    obs = check_obs(obs).astype(np.float64)
    n = len(obs)
    scores = np.zeros((n, N_ACTIONS))
    target = obs[:, OBS_LAYOUT["target_direction"]]  # [n, 3]
    cover = obs[:, OBS_LAYOUT["coverage_local"]]  # [n, 4] x+, x-, y+, y-
    obst = obs[:, OBS_LAYOUT["obstacle_proximity"]]
    nofly = obs[:, OBS_LAYOUT["nofly_proximity"]]
    agent = obs[:, OBS_LAYOUT["agent_proximity"]]
    depth = obs[:, OBS_LAYOUT["depth"]][:, 0]
    temp_grad = obs[:, OBS_LAYOUT["temperature_gradient"]]

    pull = w.target * target[:, _AXIS] * _SIGN
    pull[:, :4] += w.coverage * cover
    # Hot spots are worth inspecting: a mild pull up the temperature gradient.
    pull += w.temperature * 0.3 * temp_grad[:, _AXIS] * _SIGN
    push = w.obstacle * obst + w.nofly * nofly + w.agent * agent
    push += w.speed * _speeding(obs)
    # Keep a safe altitude band: not too close to the surface, not pressed to the ceiling.
    alt = np.zeros((n, 6))
    alt[:, 4] = w.altitude * (depth < 0.25)
    alt[:, 5] = -w.altitude * (depth < 0.35)
    scores[:, list(DIRECTION_ACTIONS)] = np.where(_blocked(obs, w), _BLOCKED, pull - push + alt)

    threat = np.maximum.reduce([obst, nofly, agent]).max(axis=1)
    scores[:, HOVER] = 0.05
    scores[:, EVADE] = np.where(threat >= w.evade_threat, 2.0 * threat, -1.0)
    energy = obs[:, OBS_LAYOUT["energy"]][:, 0]
    scores[:, LAND] = np.where(energy < 0.05, 5.0, -2.0)
    return scores


def _speeding(obs: np.ndarray) -> np.ndarray:
    """Moves that speed up into a velocity violation, bool ``[n, 6]`` (DIRECTIONS order).

    Repeating a move while already moving that way speeds up: a violation at the velocity
    limit, and above the safe speed (1 cell per step) with an obstacle ahead.
    """
    speed_along = np.clip(obs[:, OBS_LAYOUT["velocity"]][:, _AXIS] * _SIGN, 0.0, None)
    near_obstacle = (speed_along > 0.0) & (obs[:, OBS_LAYOUT["obstacle_proximity"]] > 0.0)
    return (speed_along > 0.99) | near_obstacle


def _blocked(obs: np.ndarray, w: PriorWeights) -> np.ndarray:
    """The hard blocks, bool ``[n, 6]``: adjacent obstacle or no-fly cell, a UAV within two."""
    near = np.maximum(
        obs[:, OBS_LAYOUT["obstacle_proximity"]], obs[:, OBS_LAYOUT["nofly_proximity"]]
    )
    return (near >= w.blocked_proximity) | (
        obs[:, OBS_LAYOUT["agent_proximity"]] >= w.blocked_agent_proximity
    )


def action_distribution(obs: np.ndarray, temperature: float = 0.25) -> np.ndarray:
    """The prior as a distribution over the 9 actions: softmax(scores / temperature)."""
    s = action_scores(obs) / temperature
    s -= s.max(axis=1, keepdims=True)
    p = np.exp(s)
    return p / p.sum(axis=1, keepdims=True)


def yields(obs: np.ndarray) -> np.ndarray:
    """Right of way by lot: bool ``[n]``, True where the hash of position and time is odd.

    A deterministic stand-in for a fair coin per agent and step (splitmix-style mixing of the
    observation's position and time fields at 1e-4 resolution).
    """
    o = check_obs(obs)
    fields = np.concatenate([o[:, OBS_LAYOUT["position"]], o[:, OBS_LAYOUT["time"]]], axis=1)
    h = np.zeros(len(o), dtype=np.uint64)
    with np.errstate(over="ignore"):
        for col in np.rint(fields * 1e4).astype(np.int64).T:
            h = (h ^ col.astype(np.uint64)) * np.uint64(0x9E3779B97F4A7C15)
            h ^= h >> np.uint64(31)
    return (h & np.uint64(1)).astype(bool)


def prior_actions(obs: np.ndarray, scores: np.ndarray | None = None) -> np.ndarray:
    """The prior's action: the best-scoring one (lowest index on ties), with the lot.

    A UAV at rest whose best action is a move hovers instead where :func:`yields`.

    Args:
        obs: Observations ``[n, OBS_DIM]``.
        scores: :func:`action_scores` of ``obs`` if the caller has them already.
    """
    obs = check_obs(obs)
    scores = action_scores(obs) if scores is None else scores
    best = scores.argmax(axis=1).astype(np.int64)
    at_rest = np.all(obs[:, OBS_LAYOUT["velocity"]] == 0.0, axis=1)
    moving = np.isin(best, DIRECTION_ACTIONS)
    return np.where(at_rest & moving & yields(obs), HOVER, best).astype(np.int64)
