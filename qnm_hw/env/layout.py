"""The observation and action layout of ``forest_uav_v0``.

It is the contract between the environment and every policy (quantum cost scoring,
spiking-network inputs, the safety guard, the rule-based prior and the baselines).

Directions are always listed in action order: x+, x-, y+, y-, z+, z-.
"""

from __future__ import annotations

import numpy as np

from qnm_hw.core.errors import ValidationError

ACTIONS: tuple[str, ...] = (
    "hover",  # 0: brake towards zero velocity, stay in the cell
    "x+",  # 1
    "x-",  # 2
    "y+",  # 3
    "y-",  # 4
    "z+",  # 5
    "z-",  # 6
    "land",  # 7
    "evade",  # 8
)
N_ACTIONS = len(ACTIONS)
DIRECTIONS: tuple[str, ...] = ("x+", "x-", "y+", "y-", "z+", "z-")
#: Action index of each direction in DIRECTIONS.
DIRECTION_ACTIONS: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
#: Per direction: the velocity axis it moves along (0 x, 1 y, 2 z) and its sign.
DIRECTION_AXIS = np.array([0, 0, 1, 1, 2, 2])
DIRECTION_SIGN = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])

#: Ordered observation fields: (name, width, meaning). All float32, normalised.
OBS_FIELDS: tuple[tuple[str, int, str], ...] = (
    ("position", 3, "x/(X-1), y/(Y-1), z/(Z-1), in [0, 1]"),
    ("velocity", 3, "velocity / v_max per axis, in [-1, 1]"),
    ("landed", 1, "1 if landed, else 0"),
    ("energy", 1, "remaining energy fraction, in [0, 1]"),
    ("time", 1, "t / max_cycles, in [0, 1]"),
    (
        "obstacle_proximity",
        6,
        "per direction: 1 - d/(r+1) for the nearest obstacle voxel (tree, canopy, ground, dynamic "
        "obstacle, world boundary) at distance d <= r along that axis ray, else 0",
    ),
    (
        "nofly_proximity",
        6,
        "per direction: same, for voxels of a no-fly zone or within its violation margin",
    ),
    ("agent_proximity", 6, "per direction: same, for other agents"),
    ("depth", 1, "height above the surface (ground or canopy) below the agent, / (Z-1), in [0, 1]"),
    ("temperature", 1, "temperature at the agent's cell, in [0, 1]"),
    ("temperature_gradient", 3, "central-difference temperature gradient, in [-1, 1]"),
    (
        "coverage_local",
        4,
        "uncovered fraction of cells within radius r, half-spaces x+, x-, y+, y-",
    ),
    ("target_direction", 3, "unit vector to the nearest target zone not fully covered, or 0"),
    ("target_distance", 1, "distance to that zone / world diagonal, in [0, 1]; 1 if none"),
    ("in_target", 1, "1 if the agent is inside a target zone, else 0"),
)


def _slices() -> dict[str, slice]:
    out: dict[str, slice] = {}
    start = 0
    for name, width, _ in OBS_FIELDS:
        out[name] = slice(start, start + width)
        start += width
    return out


#: Field name -> slice into the observation vector.
OBS_LAYOUT: dict[str, slice] = _slices()
OBS_DIM: int = sum(width for _, width, _ in OBS_FIELDS)
SENSOR_RADIUS_DEFAULT = 3


def field_indices(fields: tuple[str, ...] | list[str]) -> np.ndarray:
    """The observation indices of ``fields``, in OBS_FIELDS order (the order given is ignored).

    ``obs[:, field_indices(fields)]`` is the observation restricted to those fields; its
    layout is :func:`view_layout`.

    Raises:
        ValidationError: an unknown or repeated field name, or no field at all.
    """
    unknown = [f for f in fields if f not in OBS_LAYOUT]
    if unknown or len(set(fields)) != len(fields) or not fields:
        raise ValidationError(
            f"observation fields must be distinct names of OBS_LAYOUT ({', '.join(OBS_LAYOUT)}); "
            f"got {list(fields)}"
        )
    chosen = [name for name, _, _ in OBS_FIELDS if name in fields]
    return np.concatenate([np.arange(OBS_LAYOUT[n].start, OBS_LAYOUT[n].stop) for n in chosen])


def view_layout(fields: tuple[str, ...] | list[str]) -> dict[str, slice]:
    """Field -> slice into ``obs[:, field_indices(fields)]`` (the fields in OBS_FIELDS order)."""
    field_indices(fields)  # validates
    out: dict[str, slice] = {}
    start = 0
    for name, width, _ in OBS_FIELDS:
        if name in fields:
            out[name] = slice(start, start + width)
            start += width
    return out


def check_obs(obs: np.ndarray) -> np.ndarray:
    """Validate a batch of observations: shape [n, OBS_DIM], finite."""
    obs = np.asarray(obs, dtype=np.float32)
    if obs.ndim != 2 or obs.shape[1] != OBS_DIM:
        raise ValidationError(
            f"observations must have shape [n_agents, {OBS_DIM}], got {obs.shape}"
        )
    if not np.isfinite(obs).all():
        raise ValidationError("observations contain NaN or infinity; check the environment output")
    return obs
