"""The 64 latent plans of the quantum planner, their meaning to the motor layer, and their cost.

A plan ``z`` is the 6-bit outcome of one agent's 6-qubit circuit, read in Qiskit's order (qubit
``q`` is bit ``q`` of the integer, bit 0 rightmost in the bitstring):

=========  ======  ===========================================================================
bits       values  meaning to the motor layer (spiking network)
=========  ======  ===========================================================================
0, 1, 2    0..7    goal heading ``h``: horizontal direction at ``45 * h`` degrees from +x
                   (0 = +x, 2 = +y, 4 = -x, 6 = -y; odd values are the diagonals)
3, 4       0..3    altitude band ``a``: target normalised height ``ALTITUDE_TARGETS[a]``
                   (0 = low, 1 = mid-low, 2 = mid-high, 3 = high; z / (Z - 1) units)
5          0, 1    caution: 1 = slow down and keep clear (evade-biased), 0 = cruise
=========  ======  ===========================================================================

The spiking network receives a plan as :func:`plan_features` (``PLAN_FEATURE_DIM`` floats:
heading cosine and sine, altitude target in [-1, 1], caution), so it never sees the raw index.

The cost ``C(z; o)`` (:func:`plan_costs`) is what the QAOA circuit minimises and what the hard
safety mask is built from; it reads the observation only through ``OBS_LAYOUT``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qnm_hw.core.errors import ValidationError
from qnm_hw.env.layout import DIRECTIONS, OBS_DIM, OBS_LAYOUT

N_PLAN_QUBITS = 6
N_PLANS = 2**N_PLAN_QUBITS
N_HEADINGS = 8
N_ALTITUDE_BANDS = 4
ALTITUDE_TARGETS: tuple[float, ...] = (0.15, 0.4, 0.65, 0.9)
ALTITUDE_NAMES: tuple[str, ...] = ("low", "mid-low", "mid-high", "high")
HEADING_NAMES: tuple[str, ...] = ("E", "NE", "N", "NW", "W", "SW", "S", "SE")
PLAN_FEATURE_DIM = 4
#: A plan is infeasible when its risk (see :func:`plan_costs`) reaches this value: with the
#: default sensor radius 3 an obstacle in the next cell along the plan's path has proximity 0.75.
SAFETY_THRESHOLD = 0.7

_Z = np.arange(N_PLANS)
PLAN_HEADING = _Z & 0b111
PLAN_ALTITUDE = (_Z >> 3) & 0b11
PLAN_CAUTION = (_Z >> 5) & 1
_ANGLE = PLAN_HEADING * (np.pi / 4)
# Exact zeros on the axes, so that +x does not "touch" +y through a 1e-17 component.
PLAN_DX = np.round(np.cos(_ANGLE), 12)
PLAN_DY = np.round(np.sin(_ANGLE), 12)
PLAN_ALT_TARGET = np.asarray(ALTITUDE_TARGETS)[PLAN_ALTITUDE]
_DIR = {name: i for i, name in enumerate(DIRECTIONS)}


def _as_plans(z: object) -> np.ndarray:
    arr = np.asarray(z)
    if arr.dtype.kind not in "iu" or np.any(arr < 0) or np.any(arr >= N_PLANS):
        raise ValidationError(f"plans must be integers in [0, {N_PLANS - 1}]; got {arr!r:.80}")
    return arr.astype(np.int64)


def decode_plan(z: int) -> dict[str, object]:
    """What plan ``z`` asks of the motor layer, as plain data (for logs and explanations).

    Args:
        z: Plan index in ``[0, 64)``.

    Returns:
        ``{"z", "heading_index", "heading_deg", "heading": (dx, dy), "altitude_band",
        "altitude_target", "caution", "label"}``.
    """
    z = int(_as_plans(np.asarray(z)))
    h, a, c = int(PLAN_HEADING[z]), int(PLAN_ALTITUDE[z]), bool(PLAN_CAUTION[z])
    return {
        "z": z,
        "heading_index": h,
        "heading_deg": 45 * h,
        "heading": (float(PLAN_DX[z]), float(PLAN_DY[z])),
        "altitude_band": a,
        "altitude_target": float(ALTITUDE_TARGETS[a]),
        "caution": c,
        "label": f"{HEADING_NAMES[h]}/{ALTITUDE_NAMES[a]}/{'cautious' if c else 'cruise'}",
    }


def plan_features(z: object) -> np.ndarray:
    """Fixed-width encoding of plans for the spiking network's extra inputs.

    Args:
        z: Integer plan indices, shape ``[n]``.

    Returns:
        float32 ``[n, PLAN_FEATURE_DIM]``: ``cos(heading), sin(heading),
        2 * altitude_target - 1, caution``.
    """
    zz = _as_plans(z).reshape(-1)
    out = np.stack(
        [PLAN_DX[zz], PLAN_DY[zz], 2.0 * PLAN_ALT_TARGET[zz] - 1.0, PLAN_CAUTION[zz]], axis=-1
    )
    return out.astype(np.float32)


@dataclass(frozen=True)
class CostWeights:
    """Weights of the three parts of the plan cost (safety, utility, prior).

    Attributes:
        safety: Weight of the soft risk (proximity along the plan's path).
        target: Weight of progress towards the nearest uncovered target zone.
        coverage: Weight of heading into uncovered cells.
        altitude: Weight of the distance between the plan's band and the preferred height.
        prior: Weight of the interpretable caution rule (cautious exactly when danger is near).
        infeasible_penalty: Added to infeasible plans so that the circuit itself learns to avoid
            them (the mask enforces the constraint exactly regardless).
        speed: Extra risk of cruising at high speed.
    """

    safety: float = 1.5
    target: float = 1.0
    coverage: float = 0.5
    altitude: float = 0.5
    prior: float = 0.2
    infeasible_penalty: float = 2.0
    speed: float = 0.3


def validate_obs(obs: object) -> np.ndarray:
    """Check observations are a finite float array ``[n_agents, OBS_DIM]``; return float64."""
    try:
        arr = np.asarray(obs, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValidationError(
            f"observations must be a numeric array of shape [n_agents, {OBS_DIM}]"
        ) from None
    if arr.ndim != 2 or arr.shape[1] != OBS_DIM:
        raise ValidationError(
            f"observations must have shape [n_agents, {OBS_DIM}], got {list(arr.shape)}; "
            "stack one OBS_LAYOUT vector per agent"
        )
    if arr.shape[0] == 0:
        raise ValidationError("observations are empty: pass at least one agent's observation")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValidationError(
            f"observation of agent {bad[0]} has a non-finite value at index {bad[1]}; "
            "fix the environment output"
        )
    return arr


def plan_risk(obs: object) -> np.ndarray:
    """Risk of each plan in [0, 1]: the danger along the directions the plan moves in.

    Danger per direction is ``max(obstacle, agent, nofly + 0.25)`` (a no-fly zone counts one
    cell closer than it is, because entering it is a violation, not just a collision risk).
    A heading involves the axis directions of its non-zero components (a diagonal involves
    two); a band above (below) the current height involves z+ (z-).

    Args:
        obs: ``[n_agents, OBS_DIM]``.

    Returns:
        float64 ``[n_agents, 64]``.
    """
    o = validate_obs(obs)
    danger = np.maximum(
        np.maximum(o[:, OBS_LAYOUT["obstacle_proximity"]], o[:, OBS_LAYOUT["agent_proximity"]]),
        np.minimum(1.0, o[:, OBS_LAYOUT["nofly_proximity"]] + 0.25)
        * (o[:, OBS_LAYOUT["nofly_proximity"]] > 0),
    )
    d = {name: danger[:, i : i + 1] for name, i in _DIR.items()}
    zero = np.zeros_like(d["x+"])
    risk_h = np.maximum.reduce(
        [
            np.where(PLAN_DX > 0, d["x+"], zero),
            np.where(PLAN_DX < 0, d["x-"], zero),
            np.where(PLAN_DY > 0, d["y+"], zero),
            np.where(PLAN_DY < 0, d["y-"], zero),
        ]
    )
    alt = o[:, OBS_LAYOUT["position"]][:, 2:3]
    dz = PLAN_ALT_TARGET[None, :] - alt
    risk_v = np.where(dz > 0.08, d["z+"], np.where(dz < -0.08, d["z-"], zero))
    return np.maximum(risk_h, risk_v)


def plan_costs(
    obs: object,
    *,
    weights: CostWeights = CostWeights(),
    threshold: float = SAFETY_THRESHOLD,
) -> tuple[np.ndarray, np.ndarray]:
    """Score all 64 plans of every agent: safety, utility and prior, plus the feasibility mask.

    Cost (lower is better), per agent and plan::

        C = safety * risk * (1 - 0.5 caution) + speed * |v| * (1 - caution)
            - (target * <heading, target_xy> + coverage * uncovered(heading)) * (1 - 0.4 caution)
            + altitude * |band target - preferred height|
            + prior * [caution != (max danger >= 0.4)]
            + infeasible_penalty * [infeasible]

    ``preferred height`` is the current height nudged by the target direction's z component
    and clipped into the band range. A plan is infeasible when its :func:`plan_risk` is at
    least ``threshold``; when every plan of an agent is infeasible, its least risky plans (ties
    included) form the fallback feasible set, so that a safe-as-possible plan always exists.

    Args:
        obs: ``[n_agents, OBS_DIM]`` observations (only ``OBS_LAYOUT`` fields are read).
        weights: Cost weights.
        threshold: Risk at which a plan becomes infeasible.

    Returns:
        ``(costs, feasible)``: float64 ``[n_agents, 64]`` and bool ``[n_agents, 64]``.
    """
    o = validate_obs(obs)
    risk = plan_risk(o)
    feasible = risk < threshold
    none = ~feasible.any(axis=1)
    if none.any():
        feasible[none] = risk[none] <= risk[none].min(axis=1, keepdims=True) + 1e-12

    caution = PLAN_CAUTION[None, :].astype(np.float64)
    speed = np.linalg.norm(o[:, OBS_LAYOUT["velocity"]], axis=1, keepdims=True) / np.sqrt(3.0)
    tgt = o[:, OBS_LAYOUT["target_direction"]]
    u_target = PLAN_DX[None, :] * tgt[:, 0:1] + PLAN_DY[None, :] * tgt[:, 1:2]
    cov = o[:, OBS_LAYOUT["coverage_local"]]  # half-spaces x+, x-, y+, y-
    norm = np.abs(PLAN_DX) + np.abs(PLAN_DY)
    u_cov = (
        np.maximum(PLAN_DX, 0) * cov[:, 0:1]
        + np.maximum(-PLAN_DX, 0) * cov[:, 1:2]
        + np.maximum(PLAN_DY, 0) * cov[:, 2:3]
        + np.maximum(-PLAN_DY, 0) * cov[:, 3:4]
    ) / norm
    alt = o[:, OBS_LAYOUT["position"]][:, 2:3]
    preferred = np.clip(alt + 0.5 * tgt[:, 2:3], ALTITUDE_TARGETS[0], ALTITUDE_TARGETS[-1])
    u_alt = np.abs(PLAN_ALT_TARGET[None, :] - preferred)
    near = (risk.max(axis=1, keepdims=True) >= 0.4).astype(np.float64)

    w = weights
    costs = (
        w.safety * risk * (1.0 - 0.5 * caution)
        + w.speed * speed * (1.0 - caution)
        - (w.target * u_target + w.coverage * u_cov) * (1.0 - 0.4 * caution)
        + w.altitude * u_alt
        + w.prior * (caution != near)
        + w.infeasible_penalty * (~feasible)
    )
    return costs, feasible


def plan_prior(costs: np.ndarray, feasible: np.ndarray, temperature: float = 0.5) -> np.ndarray:
    """The interpretable prior over plans: ``softmax(-C / T)`` restricted to feasible plans.

    This is the symbolic template the KL regulariser pulls the quantum policy towards when the
    trainer supplies no prior of its own.

    Returns:
        float64 ``[n_agents, 64]``, rows summing to 1, zero on infeasible plans.
    """
    if temperature <= 0:
        raise ValidationError(f"prior temperature must be > 0, got {temperature}")
    logits = np.where(feasible, -np.asarray(costs, dtype=np.float64) / temperature, -np.inf)
    logits = logits - logits.max(axis=1, keepdims=True)
    e = np.exp(logits)
    return e / e.sum(axis=1, keepdims=True)
