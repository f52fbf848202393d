"""Motion of the dynamic obstacles and the UAVs, vectorised over all of them.

The exact rules (speed build-up, collisions, land, evade) are documented in the module
docstring of :mod:`qnm_hw.env.forest_uav_v0`; this file implements them. Everything works on
flat indices into the padded occupancy grid (see :mod:`qnm_hw.env.world`): a move of speed s is
one gather of ``v_max`` cells per agent, masked to the first s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qnm_hw.env.config import ForestConfig
from qnm_hw.env.layout import ACTIONS, N_ACTIONS
from qnm_hw.env.world import (
    AGENT,
    BOUND,
    DIR_VEC,
    DYN,
    NO_DIR,
    NOFLY,
    NOFLY_NEAR,
    OPPOSITE,
    SOLID,
    World,
)

HOVER = ACTIONS.index("hover")
LAND = ACTIONS.index("land")
EVADE = ACTIONS.index("evade")
Z_MINUS = 5  # index of "z-" in DIRECTIONS
#: Direction index commanded by each action (NO_DIR for hover, land, evade).
ACTION_DIR = np.array([NO_DIR, 0, 1, 2, 3, 4, 5, NO_DIR, NO_DIR], dtype=np.int64)

#: What stops a UAV's move (cell by cell): static solids, the boundary, dynamic obstacles.
MOVE_BLOCK = SOLID | BOUND | DYN
#: What reverses a dynamic obstacle: static solids, the boundary, UAVs.
OBSTACLE_BLOCK = SOLID | BOUND | AGENT
#: Threats that evade keeps away from.
THREAT = SOLID | BOUND | DYN | AGENT | NOFLY


def _byte_lut(mask: np.uint8) -> np.ndarray:
    """Bool [256]: whether a grid byte holds any bit of ``mask`` (one gather instead of &, !=)."""
    return (np.arange(256, dtype=np.uint8) & mask) != 0


MOVE_BLOCKED = _byte_lut(MOVE_BLOCK)
OBSTACLE_BLOCKED = _byte_lut(OBSTACLE_BLOCK)
ON_SURFACE = _byte_lut(SOLID | BOUND)
EVADE_FREE = ~_byte_lut(THREAT | NOFLY_NEAR)

E_AIRBORNE = 0.5  # energy per step spent staying aloft
E_PER_CELL = 1.0  # energy per cell moved


@dataclass(eq=False)
class Fleet:
    """Mutable state of the UAVs (index i is agent ``uav_i``).

    Attributes:
        pos: integer voxel positions [n, 3].
        heading: direction index into DIRECTIONS, or NO_DIR at rest [n].
        speed: cells per step along ``heading``, 0..v_max [n].
        landed: sitting on the surface [n].
        energy: remaining energy units [n].
        alive: not terminated [n].
        f: padded flat index of each cell [n] (kept in step with ``pos``).
        n_landed: number of landed agents.
    """

    pos: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    landed: np.ndarray
    energy: np.ndarray
    alive: np.ndarray
    f: np.ndarray
    n_landed: int = 0

    @property
    def velocity(self) -> np.ndarray:
        """Velocity in cells per step, int [n, 3]."""
        return DIR_VEC[self.heading] * self.speed[:, None]


@dataclass(eq=False)
class Obstacles:
    """Dynamic obstacles: padded flat cells ``f`` [m] and headings [m] (DIRECTIONS indices).

    Attributes:
        f: flat index of each obstacle's cell in the padded grid.
        heading: direction of travel.
        world: gives positions back from flat indices.
    """

    f: np.ndarray
    heading: np.ndarray
    world: World

    @property
    def pos(self) -> np.ndarray:
        """Integer positions [m, 3]."""
        return self.world.unflat(self.f)


@dataclass(eq=False)
class MoveResult:
    """What happened to each UAV in one step (arrays over all agents)."""

    collided: np.ndarray
    overspeed: np.ndarray
    cells_moved: np.ndarray  # moves go along one axis, so this is also the distance
    energy_used: np.ndarray


class Motion:
    """Precomputed flat offsets for moves, and the two motion steps.

    Args:
        world: gives the padded grid's strides (the same for every world of one config).
        cfg: v_max and sensor radius.
    """

    def __init__(self, world: World, cfg: ForestConfig) -> None:
        self.world = world
        self.strides = world.strides
        self.v_max = cfg.v_max
        r = cfg.sensor_radius
        self.r = r
        s = world.strides
        self.dir_off = DIR_VEC @ s  # flat offset of one step per direction (0 for NO_DIR)
        k = np.arange(1, cfg.v_max + 1)
        # Flat offsets of the cells a move of up to v_max visits, per direction [7, v_max],
        # and which of them a move of speed s uses: path_mask[s] = k <= s.
        self.path_off = self.dir_off[:, None] * k[None, :]
        self.path_mask = k[None, :] <= np.arange(cfg.v_max + 1)[:, None]
        n = cfg.n_agents
        self.row_base = np.arange(n) * cfg.v_max  # rows of [n, v_max] raveled
        # Constant arrays for np.where (numpy converts a Python scalar on every call).
        self.no_dir = np.full(n, NO_DIR, dtype=np.int64)
        self.zero = np.zeros(n, dtype=np.int64)
        self.one = np.ones(n, dtype=np.int64)
        self.z_minus = np.full(n, Z_MINUS, dtype=np.int64)
        self.none_landed = np.zeros(n, dtype=bool)
        self.none_landed.setflags(write=False)
        # Displacement and energy of a move of s cells in direction d: step_vec[d * (v+1) + s].
        self.step_vec = (DIR_VEC[:, None, :] * np.arange(cfg.v_max + 1)[None, :, None]).reshape(
            -1, 3
        )
        self.step_energy = E_AIRBORNE + E_PER_CELL * np.arange(cfg.v_max + 1, dtype=np.float64)
        self.speed_up = np.minimum(np.arange(cfg.v_max + 1) + 1, cfg.v_max)
        steps = np.arange(1, r + 1)
        self.ray_off = self.dir_off[:6, None] * steps[None, :]  # [6 dirs, r]
        # Rays from each evade candidate cell c (a neighbour): [6 candidates, 6 dirs, r].
        self.cand_ray_off = self.dir_off[:6, None, None] + self.ray_off[None, :, :]
        mask = np.full((6, 6, r), THREAT, dtype=np.uint8)
        for c in range(6):
            # The first cell back towards the evader is the evader itself: not a threat.
            mask[c, OPPOSITE[c], 0] = THREAT & ~AGENT
        # lut[(c, d, j) * 256 + byte] = r - j if the byte holds a threat bit of mask[c, d, j]
        # else 0; the max along a ray is r + 1 - (distance of its nearest threat).
        b = np.arange(256, dtype=np.uint8)
        hits = (b[None, None, None, :] & mask[..., None]) != 0
        self.evade_lut = (hits * (r - np.arange(r))[None, None, :, None]).astype(np.int8).ravel()
        self.evade_base = (np.arange(6 * 6 * r) * 256).reshape(6, 6, r)
        # score[packed six ray values] = max * (6 (r + 1) + 1) + sum (smaller is safer).
        self.evade_pack = (r + 1) ** np.arange(6)
        digits = (np.arange((r + 1) ** 6)[:, None] // self.evade_pack[None, :]) % (r + 1)
        self.evade_score = digits.max(axis=1) * (6 * (r + 1) + 1) + digits.sum(axis=1)
        self.evade_blocked = self.evade_score.max() + 1
        self.cand_base = np.arange(cfg.n_agents) * 6

    def bind(self, world: World) -> None:
        """Use another world of the same config (its grid geometry is the same)."""
        assert np.array_equal(world.strides, self.strides)
        self.world = world

    def move_obstacles(self, occ: np.ndarray, obs: Obstacles) -> None:
        """Advance each obstacle one cell; blocked -> reverse; blocked both ways -> stay.

        Updates ``obs`` and the DYN bits of the flat grid ``occ`` in place.
        """
        f = obs.f
        if len(f) == 0:
            return
        occ[f] &= ~DYN
        h = obs.heading
        blocked = OBSTACLE_BLOCKED[occ[f + self.dir_off[h]]]
        h = np.where(blocked, OPPOSITE[h], h)
        nxt = f + self.dir_off[h]
        stuck = blocked & OBSTACLE_BLOCKED[occ[nxt]]
        obs.f = np.where(stuck, f, nxt)
        obs.heading = h
        occ[obs.f] |= DYN

    def evade_directions(self, occ: np.ndarray, f: np.ndarray, threat: np.ndarray) -> np.ndarray:
        """Evade choice for UAVs at flat cells ``f`` [k]: a direction index or NO_DIR.

        ``threat`` [k] says whether the UAV's latest observation shows a threat (a nonzero
        obstacle, no-fly or agent proximity). Without one, or with no free neighbour, the
        result is NO_DIR (evade acts as hover). Otherwise it is the free neighbour (not solid,
        boundary, obstacle, UAV, no-fly zone or its margin) whose nearest threat along its six
        rays (within r) is farthest; ties go to the larger sum of the six ray distances, then
        to DIRECTIONS order.
        """
        free = EVADE_FREE[occ[f[:, None] + self.dir_off[None, :6]]]
        g = occ[f[:, None, None, None] + self.cand_ray_off[None]]  # [k, 6, 6, r]
        near = self.evade_lut[self.evade_base + g].max(axis=3)  # r + 1 - distance, [k, 6, 6]
        # Lower is better: the nearest threat first, then the sum over the six rays (a lookup
        # on the six ray values packed in base r + 1).
        score = self.evade_score[near @ self.evade_pack]
        best = np.where(free, score, self.evade_blocked).argmin(axis=1)
        ok = threat & free.ravel()[self.cand_base[: len(f)] + best]
        return np.where(ok, best, self.no_dir[: len(f)])

    def _advance(
        self,
        occ: np.ndarray,
        f_old: np.ndarray,
        travel_dir: np.ndarray,
        travel: np.ndarray,
        land: np.ndarray | None,
        alive: np.ndarray,
        all_alive: bool,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cells advanced, end cells and collisions of a simultaneous move of every UAV."""
        # Cell by cell along the path: stop before the first blocked cell.
        blocked = MOVE_BLOCKED[occ[f_old[:, None] + self.path_off[travel_dir]]]
        blocked &= self.path_mask[travel]
        first = blocked.argmax(axis=1)
        hit = blocked.ravel()[self.row_base + first]
        adv = np.where(hit, first, travel)
        collided = hit & ~land if land is not None else hit  # a blocked landing waits (or sits)
        f_new = f_old + self.dir_off[travel_dir] * adv

        # UAVs move simultaneously: a shared end cell or a swap is a collision for everyone
        # involved, and the movers among them go back to their cells (repeated until stable).
        bumped = _conflicts(f_old.tolist(), f_new.tolist(), None if all_alive else alive.tolist())
        if bumped is not None:
            back = np.array(bumped[1], dtype=bool)
            adv[back] = 0
            f_new[back] = f_old[back]
            collided |= np.array(bumped[0], dtype=bool)
        return adv, f_new, collided

    def move_agents(
        self,
        occ: np.ndarray,
        fleet: Fleet,
        actions: np.ndarray,
        f_old: np.ndarray,
        all_alive: bool,
        sensed: np.ndarray,
    ) -> MoveResult:
        """Apply one step of actions to the fleet; updates ``fleet`` and AGENT bits in place.

        Args:
            occ: the flat padded occupancy grid.
            fleet: the UAVs.
            actions: one action index per agent (ignored for agents not alive).
            f_old: padded flat index of each UAV's cell.
            all_alive: whether every agent is alive (skips the masking).
            sensed: each UAV's latest proximity readings [n, 18] (evade reacts to them).
        """
        alive = fleet.alive
        a = actions if all_alive else np.where(alive, actions, HOVER)
        if min(fleet.energy.tolist()) <= 0:
            a = np.where(alive & (fleet.energy <= 0), LAND, a)  # no energy: must land
        act = a.tolist()  # membership tests on a short list beat numpy reductions
        landed0 = fleet.landed
        any_landed = fleet.n_landed > 0

        d = ACTION_DIR[a]
        if EVADE in act:
            ev = a == EVADE
            d[ev] = self.evade_directions(occ, f_old[ev], sensed[ev].max(axis=1) > 0)
        moving = d != NO_DIR

        same = (fleet.heading == d) & moving
        overspeed = same & (fleet.speed == self.v_max)
        speed = np.where(same, self.speed_up[fleet.speed], moving)
        has_land = LAND in act
        if has_land:
            land = a == LAND
            descend = land & ~landed0 if any_landed else land
            travel_dir = np.where(descend, self.z_minus, d)
            travel = np.where(descend, self.one, speed)
        else:
            travel_dir, travel = d, speed

        adv, f_new, collided = self._advance(
            occ, f_old, travel_dir, travel, land if has_land else None, alive, all_alive
        )
        moved = travel_dir * (self.v_max + 1) + adv
        new_pos = fleet.pos + self.step_vec[moved]
        used = self.step_energy[adv]

        if has_land or any_landed:
            stays = land | (landed0 & ~moving) if has_land else landed0 & ~moving
            landed = stays & ON_SURFACE[occ[f_new - 1]]  # z stride is 1
            if not all_alive:
                landed &= alive
            stop = collided | landed | ~moving
            used *= ~(landed0 & landed)  # sitting costs nothing
            fleet.n_landed = int(np.count_nonzero(landed))
        else:
            landed = self.none_landed
            stop = collided | ~moving
        _occupy(occ, f_old, f_new, None if all_alive else alive, used, collided, overspeed)
        energy = fleet.energy - used
        if min(energy.tolist()) < 0:
            energy = np.maximum(energy, 0.0)
        fleet.pos = new_pos
        fleet.f = f_new
        fleet.heading = np.where(stop, self.no_dir, d)
        fleet.speed = np.where(stop, self.zero, speed)
        fleet.landed = landed
        fleet.energy = energy
        return MoveResult(collided, overspeed, adv, used)


def slip_actions(
    actions: np.ndarray, p: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Actuator noise: each action replaced, with probability ``p``, by a different one.

    The replacement is uniform over the ``N_ACTIONS - 1`` other actions. Both draws are made
    for every agent at every step, so the stream advances the same whatever ``p`` is.

    Returns:
        ``(executed actions, slipped mask)``.
    """
    u = rng.random(len(actions))
    shift = rng.integers(1, N_ACTIONS, len(actions))
    slipped = u < p
    executed = np.where(slipped, (actions + shift) % N_ACTIONS, actions).astype(np.int64)
    return executed, slipped


def wind_drift(
    occ: np.ndarray, fleet: Fleet, direction: int, gust: np.ndarray, dir_off: np.ndarray
) -> np.ndarray:
    """Push each gusted UAV one cell along ``direction``; updates ``fleet`` and ``occ`` in place.

    A gust moves a UAV only into a free cell (nothing of :data:`MOVE_BLOCK`, no other UAV);
    UAVs are pushed one after another in index order, so two never end in one cell. Its
    heading and speed stay as they were (the wind displaces, it does not command).

    Args:
        occ: The flat padded occupancy grid.
        fleet: The UAVs (after their own move).
        direction: Index into DIRECTIONS (horizontal: 0..3).
        gust: ``[n]`` bool, which UAVs a gust hits (alive and airborne ones only).
        dir_off: Flat offset of one step per direction (:attr:`Motion.dir_off`).

    Returns:
        ``[n]`` bool, the UAVs that moved.
    """
    moved = np.zeros(len(gust), dtype=bool)
    if not gust.any():
        return moved
    f, pos = fleet.f.copy(), fleet.pos.copy()
    step = int(dir_off[direction])
    for i in np.flatnonzero(gust):
        cell = f[i] + step
        if MOVE_BLOCKED[occ[cell]] or occ[cell] & AGENT:
            continue
        occ[f[i]] &= ~AGENT
        occ[cell] |= AGENT
        f[i] = cell
        pos[i] += DIR_VEC[direction]
        moved[i] = True
    fleet.f, fleet.pos = f, pos
    return moved


def _occupy(
    occ: np.ndarray,
    f_old: np.ndarray,
    f_new: np.ndarray,
    alive: np.ndarray | None,
    used: np.ndarray,
    collided: np.ndarray,
    overspeed: np.ndarray,
) -> None:
    """Move the AGENT bits; with some UAVs gone (``alive``), mask what they did, in place."""
    if alive is None:
        occ[f_old] &= ~AGENT
        occ[f_new] |= AGENT
        return
    used *= alive
    occ[f_old[alive]] &= ~AGENT
    occ[f_new[alive]] |= AGENT
    collided &= alive
    overspeed &= alive


def _conflicts(
    old: list[int], new: list[int], alive: list[bool] | None
) -> tuple[list[bool], list[bool]] | None:
    """Agent-agent collisions among simultaneous moves, on Python lists (n is small).

    Returns None when there is none, else (collided flags, reverted flags). Movers caught in
    a shared end cell or a swap return to their old cell; that can create new conflicts with
    agents that moved into those cells, so this repeats until no conflict is left.
    """
    n = len(old)
    if alive is None:
        key, okey = list(new), list(old)
    else:
        key = [new[i] if alive[i] else -1 - i for i in range(n)]
        okey = [old[i] if alive[i] else -1 - n - i for i in range(n)]
    movers_from = {o for k, o in zip(key, okey, strict=True) if k != o}
    if len(set(key)) == n and movers_from.isdisjoint(key):
        return None  # distinct end cells and nobody moved into a mover's old cell
    collided = [False] * n
    reverted = [False] * n
    for _ in range(n + 1):
        where: dict[int, int] = {}
        for k in key:
            where[k] = where.get(k, 0) + 1
        at_old = {o: i for i, o in enumerate(okey)}
        conflict = [where[k] > 1 for k in key]
        for i in range(n):
            j = at_old.get(key[i])
            if j is not None and j != i and key[j] == okey[i]:
                conflict[i] = conflict[j] = True
        if not any(conflict):
            break
        changed = False
        for i in range(n):
            if conflict[i]:
                collided[i] = True
                if key[i] != okey[i]:
                    key[i] = okey[i]
                    reverted[i] = changed = True
        if not changed:
            break
    return collided, reverted
