"""Coverage bookkeeping, the reward, and the safety-cost channel of ``forest_uav_v0``.

Coverage lives on a 2-D grid of ground cells padded by the sensor radius, so a footprint or a
sensor window around any agent is one gather with precomputed flat offsets. Cells inside a
no-fly zone are not part of the mission (not coverable).
"""

from __future__ import annotations

import functools

import numpy as np

from qnm_hw.env.config import ForestConfig, RewardWeights
from qnm_hw.env.world import World

# Violation bits, reported as they are in infos[agent]["violation"] (an int: numeric infos are
# what RL libraries that stack infos into tensors, such as TorchRL's PettingZooWrapper, accept).
V_COLLISION, V_NOFLY, V_VELOCITY = 1, 2, 4
#: Bit ``1 << i`` of a violation code is ``VIOLATION_KINDS[i]``.
VIOLATION_KINDS: tuple[str, ...] = ("collision", "nofly", "velocity")


@functools.lru_cache(maxsize=16)
def _geometry(
    X: int, Y: int, q: int, fr: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Footprint and window offsets, half-space masks and 1 / (in-world cells per half).

    The offsets index the padded coverage grid; the last array holds, per padded cell, one
    over the number of in-world cells in each half of the sensor window (0 if none).

    Depends only on the world's X, Y and the radii, so it is computed once per config.
    """
    y2 = Y + 2 * q
    dx, dy = np.meshgrid(np.arange(-fr, fr + 1), np.arange(-fr, fr + 1), indexing="ij")
    foot = (dx * y2 + dy).ravel()
    dx, dy = np.meshgrid(np.arange(-q, q + 1), np.arange(-q, q + 1), indexing="ij")
    win = (dx * y2 + dy).ravel()
    dx, dy = dx.ravel(), dy.ravel()
    halves = np.stack([dx > 0, dx < 0, dy > 0, dy < 0], axis=1).astype(np.float32)
    in_world = np.zeros((X + 2 * q, y2), dtype=np.float32)
    in_world[q : q + X, q : q + Y] = 1.0
    xs, ys = np.meshgrid(np.arange(q, q + X), np.arange(q, q + Y), indexing="ij")
    inner = (xs * y2 + ys).ravel()
    den = in_world.ravel()[inner[:, None] + win[None, :]] @ halves
    inv_den = np.zeros((in_world.size, 4), dtype=np.float32)
    inv_den[inner] = np.where(den > 0, 1.0 / np.maximum(den, 1.0), 0.0)
    for a in (foot, win, halves, inv_den):
        a.setflags(write=False)
    return foot, win, halves, inv_den


class Coverage:
    """Which ground cells have been covered, and per-zone progress.

    Ground cells live on a grid padded by ``world.cov_pad`` (the sensor radius); positions are
    addressed by the third column of :meth:`World.index`.

    Args:
        world: the episode's world (zones, no-fly zones).
        cfg: sensor radius, footprint radius and reward weights.
    """

    def __init__(self, world: World, cfg: ForestConfig) -> None:
        X, Y, _ = world.size
        q = world.cov_pad
        self.q, self.size = q, (X, Y)
        shape = (X + 2 * q, Y + 2 * q)
        inner = (slice(q, q + X), slice(q, q + Y))
        coverable = ~world.nofly_mask
        self.coverable = coverable
        self.unc = np.zeros(shape, dtype=np.float32)  # 1 = coverable and not yet covered
        self.unc[inner] = coverable
        w: RewardWeights = cfg.reward_weights
        self.value = np.zeros(shape, dtype=np.float64)
        self.value[inner] = (
            w.coverage * np.where(world.zone_of >= 0, w.target_bonus, 1.0) * coverable
        )
        self.zone = np.full(shape, -1, dtype=np.int64)
        self.zone[inner] = np.where(coverable, world.zone_of, -1)
        self.n_zones = len(world.target_boxes)
        self.zone_total = np.bincount(self.zone[self.zone >= 0], minlength=self.n_zones)
        self.zone_left = self.zone_total.copy()
        self.n_done = int(np.count_nonzero(self.zone_left == 0))  # fully covered zones
        self.n_coverable = int(coverable.sum())
        self.n_covered = 0
        self._unc, self._value, self._zone = self.unc.ravel(), self.value.ravel(), self.zone.ravel()
        self._stamp = np.zeros(self._unc.size, dtype=np.int64)
        self._zone1 = self._zone + 1
        self.foot_off, self.win_off, self.halves, self.inv_den = _geometry(
            X, Y, q, cfg.footprint_radius
        )
        self._order = np.arange(cfg.n_agents * len(self.foot_off))  # 0, 1, 2, ... for stamps

    def mark_covered(self, covered: np.ndarray) -> None:
        """Mark ground cells (bool [X, Y]) covered without reward (hand-made start states)."""
        xs, ys = np.nonzero(covered)
        cells = np.unique((xs + self.q) * self.unc.shape[1] + ys + self.q)
        self._take(cells[self._unc[cells] > 0])

    def _take(self, cells: np.ndarray) -> None:
        """Mark distinct, still uncovered ``cells`` covered and update zone progress."""
        self._unc[cells] = 0.0
        self.n_covered += len(cells)
        if self.n_zones:
            # Zone ids shifted by one, so cells outside every zone land in bin 0.
            got = np.bincount(self._zone1[cells], minlength=self.n_zones + 1)[1:]
            if got.any():
                self.zone_left -= got
                self.n_done = int(np.count_nonzero(self.zone_left == 0))

    def cover(self, g: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Cover the footprints around coverage-grid cells ``g`` [n] where ``mask``.

        A newly covered cell is worth its value (coverage weight, times the target bonus in
        a target zone); a cell that several agents cover first in the same step is split
        equally between them.

        Returns:
            Each agent's credit [n].
        """
        credit = np.zeros(len(g))
        if mask.all():
            idx = slice(None)
            cells = g[:, None] + self.foot_off[None, :]
        else:
            idx = np.flatnonzero(mask)
            if len(idx) == 0:
                return credit
            cells = g[idx, None] + self.foot_off[None, :]
        new = self._unc[cells] > 0
        fresh = cells[new]
        if len(fresh) == 0:
            return credit
        # Shared first covers are rare: detect them with a stamp (a repeated cell keeps only
        # one of its positions, so some position reads back another's number).
        stamp = self._stamp
        order = self._order[: len(fresh)]
        stamp[fresh] = order
        if not np.count_nonzero(stamp[fresh] != order):
            credit[idx] = (self._value[cells] * new).sum(axis=1)
            self._take(fresh)
        else:
            uniq, counts = np.unique(fresh, return_counts=True)
            share = np.zeros_like(self._value)
            share[uniq] = self._value[uniq] / counts
            credit[idx] = (share[cells] * new).sum(axis=1)
            self._take(uniq)
        return credit

    def local_uncovered(self, g: np.ndarray) -> np.ndarray:
        """Uncovered fraction of in-world cells within radius r, halves x+, x-, y+, y- [n, 4]."""
        return (self._unc[g[:, None] + self.win_off[None, :]] @ self.halves) * self.inv_den[g]

    @property
    def fraction(self) -> float:
        """Covered fraction of coverable ground cells."""
        return self.n_covered / self.n_coverable if self.n_coverable else 1.0

    @property
    def zone_fraction(self) -> np.ndarray:
        """Covered fraction per target zone [nz]."""
        tot = np.maximum(self.zone_total, 1)
        return np.where(self.zone_total > 0, 1.0 - self.zone_left / tot, 1.0)

    def covered_mask(self) -> np.ndarray:
        """Covered ground cells, bool [X, Y] (no-fly cells count as not covered)."""
        X, Y = self.size
        q = self.q
        return (self.unc[q : q + X, q : q + Y] == 0) & self.coverable


def reward(
    w: RewardWeights, credit: np.ndarray, collided: np.ndarray, energy_used: np.ndarray
) -> np.ndarray:
    """Per-agent reward: coverage credit - collision penalty - energy cost.

    The safety cost is *not* part of this (it is the separate ``cost`` channel); the
    collision penalty is the only safety-related term and it is documented as such.
    """
    return credit - w.collision * collided - w.energy * energy_used
