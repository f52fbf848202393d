"""The shield: a post-posed safety layer any policy can wear (Alshiekh et al. 2018).

"Safe Reinforcement Learning via Shielding" (AAAI 2018): the policy proposes, the shield checks
each proposal against a safety specification and replaces an unsafe one by a safe action; the
environment executes the shield's choice. Here the specification is read off each agent's own
observation (:func:`unsafe_actions`: a move into an adjacent obstacle, no-fly cell or UAV, one
that ends the step faster than ``v_safe``, or an ``evade`` that may repeat the current heading's
move), so the shield is factored per agent and needs no
communication, as ElSayed-Aly et al. 2021 ("Safe Multi-Agent Reinforcement Learning via
Shielding", AAMAS) factor theirs. Hover is never unsafe, so a safe action always exists.

What the learner does with a vetoed proposal (shield-aware learning) belongs to the learner:
:meth:`qnm_hw.algorithms.base.Algorithm.observe_vetoed`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qnm_hw.env.layout import (
    ACTIONS,
    DIRECTION_ACTIONS,
    DIRECTION_AXIS,
    DIRECTION_SIGN,
    N_ACTIONS,
    OBS_LAYOUT,
    check_obs,
)

EVADE = ACTIONS.index("evade")
#: The three proximity fields (obstacle, no-fly, agent): the threats ``evade`` reacts to.
_PROXIMITY = slice(OBS_LAYOUT["obstacle_proximity"].start, OBS_LAYOUT["agent_proximity"].stop)


def unsafe_actions(
    obs: np.ndarray, *, sensor_radius: int = 3, v_max: int = 3, v_safe: int = 1
) -> np.ndarray:
    """The shield: actions whose violation the observation predicts, bool ``[n, 9]``.

    A move along direction k advances ``s'`` cells (``min(s + 1, v_max)`` if the UAV already
    moves along k at speed s, else 1), so it is unsafe when it commands a speed beyond
    ``v_max`` (s = v_max), when the nearest obstacle or no-fly voxel (with its margin) along k
    is at most ``s'`` cells away (collision / no-fly violation), another UAV at most ``s' + 1``
    (it may advance too), or when ``s' > v_safe`` (velocity violation: the forest counts one
    when the UAV ends the step faster than ``v_safe`` with an obstacle within r ahead, and the
    ``s'`` cells it advances bring unseen cells into that range, so the move is unsafe in some
    forest consistent with the observation; see
    :func:`qnm_hw.spiking.guard.safe_speed_threshold` for the measured reason). Distances come
    from the proximities ``1 - d / (r + 1)``.

    ``evade`` is a move too (``forest_uav_v0``): with a threat sensed (any nonzero proximity)
    it moves to the free neighbour the environment scores safest, with the move's speed rule,
    so an evade towards the current heading speeds up like a repeated move. The observation
    cannot tell which neighbour it picks (the choice reads rays from the neighbours), so evade
    is unsafe when a threat is sensed and the repeat of the current heading's move is unsafe
    (at rest or with nothing sensed it moves one cell or hovers: safe, its neighbour being free
    when it moves). Hover and land are never unsafe (hover brakes to rest in the cell, so a
    safe action always exists). Not seen by any rule here: UAVs that enter the same cell from
    off the axis rays (a UAV one cell diagonally away).

    Args:
        obs: Observations ``[n, OBS_DIM]``.
        sensor_radius: The environment's sensor radius r (rays of r cells).
        v_max: The velocity limit, cells per step.
        v_safe: The safe speed near obstacles.
    """
    obs = check_obs(obs).astype(np.float64)
    r1 = sensor_radius + 1.0

    def dist(field: str) -> np.ndarray:
        prox = obs[:, OBS_LAYOUT[field]]
        return np.where(prox > 0, np.rint(r1 * (1.0 - prox)), np.inf)

    along = obs[:, OBS_LAYOUT["velocity"]][:, DIRECTION_AXIS] * DIRECTION_SIGN
    speed = np.rint(np.clip(along, 0.0, None) * v_max)
    advance = np.where(speed > 0, np.minimum(speed + 1, v_max), 1.0)
    moves = (
        (speed >= v_max)
        | (np.minimum(dist("obstacle_proximity"), dist("nofly_proximity")) <= advance)
        | (dist("agent_proximity") <= advance + 1)
        | (advance > v_safe)
    )
    out = np.zeros((len(obs), N_ACTIONS), dtype=bool)
    out[:, list(DIRECTION_ACTIONS)] = moves
    sensed = (obs[:, _PROXIMITY] > 0).any(axis=1)  # evade moves only on a sensed threat
    out[:, EVADE] = sensed & (moves & (speed > 0)).any(axis=1)
    return out


@dataclass(frozen=True)
class Shield:
    """The shield of one environment: its sensing and velocity limits.

    Attributes:
        sensor_radius: The forest's sensor radius r (rays of r cells).
        v_max: The velocity limit, cells per step.
        v_safe: The safe speed near obstacles.
    """

    sensor_radius: int = 3
    v_max: int = 3
    v_safe: int = 1

    def unsafe(self, obs: np.ndarray) -> np.ndarray:
        """:func:`unsafe_actions` of ``obs`` with this environment's limits, bool ``[n, 9]``."""
        return unsafe_actions(
            obs, sensor_radius=self.sensor_radius, v_max=self.v_max, v_safe=self.v_safe
        )

    def apply(
        self, obs: np.ndarray, proposed: np.ndarray, ranking: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The actions to execute and where the shield vetoed the proposal.

        Args:
            obs: Observations ``[n, OBS_DIM]``.
            proposed: The policy's actions ``[n]``.
            ranking: Per agent, a score of every action ``[n, 9]`` (higher is preferred: the
                policy's Q-values or probabilities); a vetoed proposal is replaced by the
                best-ranked safe action (ties: the lowest index, hover first).

        Returns:
            ``(executed [n] int64, vetoed [n] bool)``; ``executed == proposed`` where not vetoed.
        """
        return replace_unsafe(self.unsafe(obs), proposed, ranking)


def replace_unsafe(
    unsafe: np.ndarray, proposed: np.ndarray, ranking: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(executed, vetoed)``: each unsafe proposal replaced by its best-ranked safe action.

    Args:
        unsafe: Bool ``[n, 9]`` (:func:`unsafe_actions`).
        proposed: Actions ``[n]``.
        ranking: Scores ``[n, 9]``, higher preferred.
    """
    proposed = np.asarray(proposed, dtype=np.int64)
    vetoed = unsafe[np.arange(len(proposed)), proposed]
    safe_best = np.where(unsafe, -np.inf, np.asarray(ranking, dtype=np.float64)).argmax(axis=1)
    return np.where(vetoed, safe_best, proposed).astype(np.int64), vetoed
