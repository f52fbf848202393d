"""Hand-made scenarios: a world and a start state written out explicitly.

Tests (and users who want one fixed map) describe every piece, and
``raw_env.from_scenario(scenario)`` builds an env whose every ``reset`` restores exactly it::

    Scenario(size=(12, 12, 6), agents=[(5, 5, 3)], solid=[(7, 5, 3)],
             obstacles=[((2, 2, 3), "x+")], nofly=[(9, 11, 0, 2)], targets=[(0, 3, 0, 3)])
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from qnm_hw.core.errors import ConfigError
from qnm_hw.env.config import ForestConfig
from qnm_hw.env.layout import DIRECTIONS
from qnm_hw.env.world import NO_DIR, SOLID, World, build_world

Box = tuple[int, int, int, int]
Cell = tuple[int, int, int]


@dataclass(frozen=True)
class Scenario:
    """An explicit world and start state.

    Attributes:
        size: (X, Y, Z).
        agents: start cell of each agent (one agent per entry).
        ground: ground height (voxels z < ground are earth), an int or an int array (X, Y), >= 1.
        solid: extra solid voxels (trunks, canopy, walls).
        nofly: no-fly zones, half-open (x0, x1, y0, y1), full height.
        targets: target zones, half-open (x0, x1, y0, y1).
        hot_spots: heat sources (x, y, z, amplitude).
        obstacles: dynamic obstacles as (cell, heading), heading one of DIRECTIONS.
        velocities: per agent (heading, speed) or None for all at rest; heading "" means none.
        landed: per agent landed flag, or None for all airborne.
        energy: per agent energy in units, or None for a full charge.
        covered: ground cells already covered at the start, bool (X, Y), or None.
    """

    size: tuple[int, int, int]
    agents: Sequence[Cell]
    ground: int | np.ndarray = 1
    solid: Sequence[Cell] = ()
    nofly: Sequence[Box] = ()
    targets: Sequence[Box] = ()
    hot_spots: Sequence[tuple[float, float, float, float]] = ()
    obstacles: Sequence[tuple[Cell, str]] = ()
    velocities: Sequence[tuple[str, int]] | None = None
    landed: Sequence[bool] | None = None
    energy: Sequence[float] | None = None
    covered: np.ndarray | None = None

    def config_overrides(self) -> dict[str, object]:
        """The options this scenario fixes (sizes and counts)."""
        return {
            "size": tuple(self.size),
            "n_agents": len(self.agents),
            "n_dynamic_obstacles": len(self.obstacles),
            "n_target_zones": len(self.targets),
            "n_nofly_zones": len(self.nofly),
            "n_hot_spots": len(self.hot_spots),
        }

    def build_world(self, cfg: ForestConfig) -> World:
        """The static world of this scenario; raises ConfigError on bad pieces."""
        X, Y, Z = cfg.size
        ground = np.broadcast_to(np.asarray(self.ground, dtype=np.int64), (X, Y)).copy()
        if ground.min() < 1 or ground.max() > Z - 2:
            raise ConfigError(f"scenario ground heights must be in [1, {Z - 2}]")
        extra = np.zeros((X, Y, Z), dtype=bool)
        for c in self.solid:
            _check_cell(c, cfg.size, "solid voxel")
            extra[tuple(c)] = True
        for name, boxes in (("nofly", self.nofly), ("targets", self.targets)):
            for b in boxes:
                x0, x1, y0, y1 = b
                if not (0 <= x0 < x1 <= X and 0 <= y0 < y1 <= Y):
                    raise ConfigError(
                        f"scenario {name} box {tuple(b)} must satisfy 0 <= x0 < x1 <= {X} and "
                        f"0 <= y0 < y1 <= {Y} (half-open)"
                    )
        hot = np.asarray(self.hot_spots, dtype=np.float64).reshape(-1, 4)
        return build_world(
            cfg,
            ground,
            extra,
            np.zeros((X, Y), dtype=bool),
            np.asarray(self.nofly, dtype=np.int64).reshape(-1, 4),
            np.asarray(self.targets, dtype=np.int64).reshape(-1, 4),
            hot,
        )

    def start_state(self, world: World, cfg: ForestConfig) -> dict[str, np.ndarray]:
        """Agent and obstacle arrays of the start state, validated against ``world``."""
        n = len(self.agents)
        pos = np.array(self.agents, dtype=np.int64).reshape(n, 3)
        opos = np.array([c for c, _ in self.obstacles], dtype=np.int64).reshape(-1, 3)
        for c in list(pos) + list(opos):
            _check_cell(tuple(int(v) for v in c), cfg.size, "agent/obstacle cell")
            if world.grid.ravel()[world.flat(c)] & SOLID:
                raise ConfigError(
                    f"scenario cell {tuple(int(v) for v in c)} is inside a solid voxel"
                )
        allc = [tuple(c) for c in np.concatenate([pos, opos])]
        if len(set(allc)) != len(allc):
            raise ConfigError("scenario agents and obstacles must occupy distinct cells")
        ohead = np.array([_heading(h) for _, h in self.obstacles], dtype=np.int64)
        heading = np.full(n, NO_DIR, dtype=np.int64)
        speed = np.zeros(n, dtype=np.int64)
        if self.velocities is not None:
            if len(self.velocities) != n:
                raise ConfigError(
                    f"scenario velocities needs {n} entries, got {len(self.velocities)}"
                )
            for i, (h, s) in enumerate(self.velocities):
                heading[i] = _heading(h) if h else NO_DIR
                speed[i] = int(s) if h else 0
                if not 0 <= speed[i] <= cfg.v_max:
                    raise ConfigError(f"scenario speed {s} must be in [0, v_max={cfg.v_max}]")
        landed = np.zeros(n, dtype=bool) if self.landed is None else np.array(self.landed, bool)
        energy = (
            np.full(n, cfg.energy_capacity)
            if self.energy is None
            else np.array(self.energy, dtype=np.float64)
        )
        if landed.shape != (n,) or energy.shape != (n,):
            raise ConfigError(f"scenario landed and energy need {n} entries each")
        covered = (
            np.zeros(cfg.size[:2], dtype=bool)
            if self.covered is None
            else np.asarray(self.covered, dtype=bool)
        )
        if covered.shape != tuple(cfg.size[:2]):
            raise ConfigError(f"scenario covered must have shape {cfg.size[:2]}")
        return {
            "pos": pos,
            "heading": heading,
            "speed": speed,
            "landed": landed,
            "energy": energy,
            "opos": opos,
            "ohead": ohead,
            "covered": covered,
        }


def _check_cell(c: Sequence[int], size: tuple[int, int, int], what: str) -> None:
    if len(c) != 3 or not all(0 <= int(v) < s for v, s in zip(c, size, strict=True)):
        raise ConfigError(f"scenario {what} {tuple(c)} is outside the world of size {size}")


def _heading(name: str) -> int:
    if name not in DIRECTIONS:
        raise ConfigError(f"scenario heading {name!r} must be one of {list(DIRECTIONS)}")
    return DIRECTIONS.index(name)
