"""Constructor options of ``forest_uav_v0``, validated before anything is built.

Every option is keyword-only and checked here, so a bad value fails with one clear line
(:class:`~qnm_hw.core.errors.ConfigError`) before a world is generated.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from qnm_hw.core.errors import ConfigError
from qnm_hw.env.layout import SENSOR_RADIUS_DEFAULT

#: Bounds of every integer option, (lowest, highest): the counts and speeds of a world that
#: builds in bounded memory and time (the paper's setting is far inside them).
_INT_BOUNDS: dict[str, tuple[int, int]] = {
    "n_agents": (1, 1024),
    "max_cycles": (1, 100_000),
    "n_dynamic_obstacles": (0, 10_000),
    "n_target_zones": (0, 100),
    "n_nofly_zones": (0, 100),
    "n_hot_spots": (0, 100),
    "v_max": (1, 16),
    "v_safe": (1, 16),
    "nofly_margin": (0, 64),
    "footprint_radius": (0, 6),
    "coverage_max_height": (0, 512),
    "obstacle_speed": (0, 16),
    "disturbance_seed": (0, 2**63 - 1),
}
#: Directions the wind may blow (horizontal), or ``random``: one drawn per episode.
WIND_DIRECTIONS = ("random", "x+", "x-", "y+", "y-")
MAX_ENERGY = 1e9
MAX_REWARD_WEIGHT = 1e6


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (see the module docstring of ``forest_uav_v0``).

    Attributes:
        coverage: reward per newly covered ground cell outside target zones.
        target_bonus: multiplier on ``coverage`` for a cell inside a target zone (>= 1).
        collision: penalty subtracted once per step in which the agent collided.
        energy: penalty per unit of energy spent (0.5 per airborne step, 1 per cell moved).
    """

    coverage: float = 1.0
    target_bonus: float = 3.0
    collision: float = 5.0
    energy: float = 0.05

    @classmethod
    def coerce(cls, value: RewardWeights | Mapping[str, Any] | None) -> RewardWeights:
        """Build from a mapping of weight names (missing ones keep their defaults)."""
        if value is None:
            return cls()
        if isinstance(value, RewardWeights):
            out = value
        elif isinstance(value, Mapping):
            names = {f.name for f in dataclasses.fields(cls)}
            unknown = sorted(set(value) - names)
            if unknown:
                raise ConfigError(
                    f"unknown reward weight(s) {unknown}; valid names are {sorted(names)}"
                )
            out = cls(**{k: _number(f"reward_weights.{k}", v) for k, v in value.items()})
        else:
            raise ConfigError(
                f"reward_weights must be a mapping such as {{'collision': 5.0}}, "
                f"got {type(value).__name__}"
            )
        for f in dataclasses.fields(cls):
            v = getattr(out, f.name)
            if not math.isfinite(v) or not 0 <= v <= MAX_REWARD_WEIGHT:
                raise ConfigError(
                    f"reward_weights.{f.name} must be a finite number in "
                    f"[0, {MAX_REWARD_WEIGHT:g}], "
                    f"got {v}"
                )
        if out.target_bonus < 1:
            raise ConfigError(
                f"reward_weights.target_bonus must be >= 1 (target cells are worth more), "
                f"got {out.target_bonus}"
            )
        return out


def _number(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ConfigError(f"{name} must be a number, got {v!r}")
    try:
        out = float(v)
    except OverflowError:
        out = math.inf
    if not math.isfinite(out):
        raise ConfigError(f"{name} must be a finite number, got {v!r}")
    return out


def _probability(name: str, v: Any) -> float:
    p = _number(name, v)
    if not 0.0 <= p <= 1.0:
        raise ConfigError(f"{name} must be a probability in [0, 1], got {p}")
    return p


def _int(name: str, v: Any, lo: int, hi: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        if hasattr(v, "__index__") and not isinstance(v, bool):
            v = v.__index__()
        else:
            raise ConfigError(f"{name} must be an integer, got {v!r}")
    if v < lo or (hi is not None and v > hi):
        bound = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ConfigError(f"{name} must be {bound}, got {v}")
    return int(v)


@dataclass(frozen=True)
class ForestConfig:
    """All constructor options of ``forest_uav_v0`` (the defaults are the paper's setting).

    Attributes:
        size: world size (X, Y, Z) in voxels; X, Y >= 6 and Z >= 4.
        n_agents: number of UAVs.
        max_cycles: episode length in steps. Default 50, the length of the paper's
            trajectory figure (10 agents over 50 timesteps).
        sensor_radius: radius r of every local sensor (rays, coverage window), 1..6.
        n_dynamic_obstacles: obstacles that patrol horizontally, one cell per step.
        n_target_zones: rectangles of ground where coverage is worth ``target_bonus``.
        n_nofly_zones: full-height rectangles of restricted airspace.
        n_hot_spots: Gaussian heat sources of the temperature field.
        tree_density: probability that a ground column holds a tree, in [0, 0.5].
        v_max: velocity limit in cells per step; speed builds up to it (see ``forest_uav_v0``).
        v_safe: the safe speed near obstacles, 1 <= v_safe <= v_max.
        nofly_margin: Chebyshev distance to a no-fly zone that already counts as a violation.
        footprint_radius: an airborne agent covers the (2f+1)^2 ground cells around it.
        coverage_max_height: coverage only counts at a height above the surface <= this.
        energy_capacity: energy units at the start of an episode; at 0 the agent must land.
        crash_terminates: whether a collision terminates the agent (default: it bounces).
        world_seed: seed of the static world (terrain, trees, zones, heat). Default 0: one
            fixed forest, as in the paper, with agents and obstacles spawned from the episode
            seed. None: a new world every episode, drawn from the episode seed.
        obstacle_speed: cells a dynamic obstacle advances per step (each cell with the
            reverse rule); 1 is the paper's forest, 0 holds them still.
        actuator_noise: probability, per agent and step, that the executed action is not the
            chosen one but one of the eight others, uniformly (a slipping actuator).
        wind: probability, per airborne agent and step, that a gust pushes it one cell along
            the wind's direction after its own move (only into a free cell: not solid,
            boundary, obstacle or another UAV; no collision, no energy).
        wind_direction: ``x+``, ``x-``, ``y+``, ``y-``, or ``random`` (one drawn per episode).
        disturbance_seed: seed of the disturbances (actuator noise, wind), mixed with the
            episode seed; they draw from their own stream, so with both at 0 every episode is
            the undisturbed one.
        reward_weights: :class:`RewardWeights` or a mapping of its fields.
        render_mode: None or "rgb_array".
    """

    size: tuple[int, int, int] = (40, 40, 10)
    n_agents: int = 10
    max_cycles: int = 50
    sensor_radius: int = SENSOR_RADIUS_DEFAULT
    n_dynamic_obstacles: int = 8
    n_target_zones: int = 4
    n_nofly_zones: int = 3
    n_hot_spots: int = 3
    tree_density: float = 0.06
    v_max: int = 3
    v_safe: int = 1
    nofly_margin: int = 1
    footprint_radius: int = 1
    coverage_max_height: int = 4
    energy_capacity: float = 100.0
    crash_terminates: bool = False
    world_seed: int | None = 0
    obstacle_speed: int = 1
    actuator_noise: float = 0.0
    wind: float = 0.0
    wind_direction: str = "random"
    disturbance_seed: int = 0
    reward_weights: RewardWeights = field(default_factory=RewardWeights)
    render_mode: str | None = None

    @classmethod
    def from_kwargs(cls, kwargs: Mapping[str, Any]) -> ForestConfig:
        """Validate keyword arguments and build the config; raises ConfigError."""
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(kwargs) - set(names))
        if unknown:
            raise ConfigError(
                f"unknown option(s) {unknown} for forest_uav_v0; valid options are {names}"
            )
        kw = dict(kwargs)
        if "size" in kw:
            kw["size"] = _size(kw["size"])
        for name, (lo, hi) in _INT_BOUNDS.items():
            if name in kw:
                kw[name] = _int(name, kw[name], lo, hi)
        if "sensor_radius" in kw:
            # The ray lookup table has 8**r entries (see sensing.py): r <= 6 keeps it small.
            kw["sensor_radius"] = _int("sensor_radius", kw["sensor_radius"], 1, 6)
        if "tree_density" in kw:
            td = _number("tree_density", kw["tree_density"])
            if not 0.0 <= td <= 0.5:
                raise ConfigError(f"tree_density must be in [0, 0.5], got {td}")
            kw["tree_density"] = td
        if "energy_capacity" in kw:
            e = _number("energy_capacity", kw["energy_capacity"])
            if not math.isfinite(e) or not 0 < e <= MAX_ENERGY:
                raise ConfigError(
                    f"energy_capacity must be a finite number in (0, {MAX_ENERGY:g}], got {e}"
                )
            kw["energy_capacity"] = e
        for name in ("actuator_noise", "wind"):
            if name in kw:
                kw[name] = _probability(name, kw[name])
        if kw.get("wind_direction", "random") not in WIND_DIRECTIONS:
            raise ConfigError(
                f"wind_direction must be one of {list(WIND_DIRECTIONS)}, "
                f"got {kw['wind_direction']!r}"
            )
        if "crash_terminates" in kw and not isinstance(kw["crash_terminates"], bool):
            raise ConfigError(
                f"crash_terminates must be True or False, got {kw['crash_terminates']!r}"
            )
        if kw.get("world_seed") is not None:
            kw["world_seed"] = _int("world_seed", kw["world_seed"], 0, 2**63 - 1)
        kw["reward_weights"] = RewardWeights.coerce(kw.get("reward_weights"))
        if kw.get("render_mode") not in (None, "rgb_array"):
            raise ConfigError(f"render_mode must be None or 'rgb_array', got {kw['render_mode']!r}")
        cfg = cls(**kw)
        cfg._check_relations()
        return cfg

    def _check_relations(self) -> None:
        if self.v_safe > self.v_max:
            raise ConfigError(f"v_safe ({self.v_safe}) must be <= v_max ({self.v_max})")
        X, Y, Z = self.size
        if self.n_agents + self.n_dynamic_obstacles > X * Y * (Z - 1):
            raise ConfigError(
                f"{self.n_agents} agents and {self.n_dynamic_obstacles} dynamic obstacles do not "
                f"fit the {X * Y * (Z - 1)} airborne cells of a {X}x{Y}x{Z} world; use fewer or "
                "a larger size"
            )
        if self.sensor_radius >= min(X, Y):
            raise ConfigError(
                f"sensor_radius ({self.sensor_radius}) must be smaller than the world's width "
                f"and depth {X}x{Y}"
            )
        if self.footprint_radius > self.sensor_radius:
            raise ConfigError(
                f"footprint_radius ({self.footprint_radius}) must be <= sensor_radius "
                f"({self.sensor_radius})"
            )

    def replace(self, **changes: Any) -> ForestConfig:
        """A validated copy with some options changed."""
        kw = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        kw.update(changes)
        return ForestConfig.from_kwargs(kw)


def _size(v: Any) -> tuple[int, int, int]:
    if isinstance(v, str | bytes) or not hasattr(v, "__len__") or len(v) != 3:
        raise ConfigError(f"size must be three integers (X, Y, Z) such as (40, 40, 10), got {v!r}")
    X, Y, Z = (_int("size", s, 1, 4_000_000) for s in v)
    if X < 6 or Y < 6 or Z < 4:
        raise ConfigError(f"size must be at least (6, 6, 4), got {(X, Y, Z)}")
    if X * Y * Z > 4_000_000:
        raise ConfigError(f"size {(X, Y, Z)} has more than 4 million voxels; use a smaller world")
    return (X, Y, Z)


#: A tiny, easy instance for learning tests: 2 agents in a 12x12x5 world, 30 steps.
TINY_KWARGS: dict[str, Any] = {
    "size": (12, 12, 5),
    "n_agents": 2,
    "max_cycles": 30,
    "n_dynamic_obstacles": 1,
    "n_target_zones": 1,
    "n_nofly_zones": 1,
    "n_hot_spots": 1,
    "tree_density": 0.03,
    "v_max": 2,
    "coverage_max_height": 3,
}
