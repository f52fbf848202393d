"""The static forest world and the padded occupancy grid that sensors and moves gather from.

A world holds terrain, trees and canopy, zones and the temperature field.

The occupancy grid is a ``uint8`` array padded by ``pad`` cells on every side, one bit per kind
of thing (see the ``SOLID`` ... ``AGENT`` constants). Padding cells carry ``BOUND``, so the world
boundary is an obstacle like any other and rays and moves never index out of range. A voxel is
addressed by its flat index into the padded grid, ``pos @ strides + base``; a ray, a move or a
sensor window is then one numpy gather with precomputed flat offsets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from qnm_hw.core.errors import ConfigError
from qnm_hw.env.config import ForestConfig

# Occupancy bits. Static bits live in World.grid; DYN and AGENT are set by the env each step.
SOLID = np.uint8(1)  # ground, trunk or canopy voxel
BOUND = np.uint8(2)  # outside the world
NOFLY = np.uint8(4)  # inside a no-fly zone
NOFLY_NEAR = np.uint8(8)  # inside or within nofly_margin (Chebyshev) of a no-fly zone
DYN = np.uint8(16)  # a dynamic obstacle
AGENT = np.uint8(32)  # a UAV

#: Unit vectors of layout.DIRECTIONS (x+, x-, y+, y-, z+, z-), plus a 7th zero row for "none".
DIR_VEC = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1], [0, 0, 0]],
    dtype=np.int64,
)
NO_DIR = 6
#: Index of the opposite direction: d ^ 1 (x+ <-> x-, ...).
OPPOSITE = np.array([1, 0, 3, 2, 5, 4, 6], dtype=np.int64)

#: Columns of World.features (gathered per agent by its unpadded flat index).
FEATURES = ("depth", "temperature", "grad_x", "grad_y", "grad_z", "in_target")


@dataclass(eq=False)
class World:
    """Static part of one episode's world (arrays are read-only by convention).

    Attributes:
        size: (X, Y, Z).
        pad: padding of ``grid`` on every side.
        grid: padded static occupancy bits, shape (X+2p, Y+2p, Z+2p), uint8.
        strides: flat-index strides of ``grid`` per axis.
        base: flat index offset of voxel (0, 0, 0).
        solid: unpadded static solid voxels, bool (X, Y, Z).
        ground: ground height per column (voxels z < ground[x, y] are earth), int (X, Y).
        tree: columns that hold a tree, bool (X, Y).
        nofly_boxes: no-fly zones as half-open (x0, x1, y0, y1), full height, int (k, 4).
        target_boxes: target zones as half-open (x0, x1, y0, y1), int (nz, 4).
        zone_of: target zone index per column, -1 outside every zone, int (X, Y).
        zone_centres: (cx, cy, cz) per target zone; cz is the lowest altitude clear of the
            zone's tallest surface, float (nz, 3).
        temperature: temperature field normalised to [0, 1], float32 (X, Y, Z).
        depth: height of each voxel above the highest solid voxel below it, int (X, Y, Z).
        depth_flat: ``depth`` raveled (indexed by the unpadded flat index).
        features: per voxel (depth/(Z-1), temperature, gradient xyz, in_target) as rows,
            indexed by the unpadded flat index (column 1 of :meth:`index`), float32
            (6, X*Y*Z).
        hot_spots: (x, y, z, amplitude) per heat source, float (h, 4).
        nofly_mask: columns inside a no-fly zone, bool (X, Y).
        index_matrix: ``pos @ index_matrix + index_offset`` gives, per position, the padded
            flat index, the unpadded flat index and the flat index into the coverage grid
            (ground cells padded by ``cov_pad``), int (3, 3).
        index_offset: see ``index_matrix``, int (3,).
        cov_pad: padding of the coverage grid.
    """

    size: tuple[int, int, int]
    pad: int
    grid: np.ndarray
    strides: np.ndarray
    base: int
    solid: np.ndarray
    ground: np.ndarray
    tree: np.ndarray
    nofly_boxes: np.ndarray
    target_boxes: np.ndarray
    zone_of: np.ndarray
    zone_centres: np.ndarray
    temperature: np.ndarray
    depth: np.ndarray
    depth_flat: np.ndarray
    features: np.ndarray
    hot_spots: np.ndarray
    nofly_mask: np.ndarray
    index_matrix: np.ndarray
    index_offset: np.ndarray
    cov_pad: int

    def flat(self, pos: np.ndarray) -> np.ndarray:
        """Flat padded-grid index of integer positions ``pos`` [..., 3]."""
        return pos @ self.strides + self.base

    def index(self, pos: np.ndarray) -> np.ndarray:
        """[n, 3]: padded flat, unpadded flat and coverage-grid flat index of each position."""
        return pos @ self.index_matrix + self.index_offset

    def unflat(self, f: np.ndarray) -> np.ndarray:
        """Integer positions [n, 3] of padded flat indices ``f`` [n]."""
        sx, sy, _ = self.strides
        return np.stack([f // sx, (f // sy) % (sx // sy), f % sy], axis=1) - self.pad

    @property
    def canopy_mask(self) -> np.ndarray:
        """Columns with a solid voxel above the ground (trunks, canopies), bool (X, Y)."""
        above = np.arange(self.size[2])[None, None, :] >= self.ground[:, :, None]
        return (self.solid & above).any(axis=2)

    def free_cells(self) -> np.ndarray:
        """Unpadded bool (X, Y, Z): not solid, not within the no-fly margin, above the surface."""
        p = self.pad
        X, Y, Z = self.size
        inner = self.grid[p : p + X, p : p + Y, p : p + Z]
        return (inner & (SOLID | NOFLY_NEAR)) == 0


def build_world(
    cfg: ForestConfig,
    ground: np.ndarray,
    solid_extra: np.ndarray,
    tree: np.ndarray,
    nofly_boxes: np.ndarray,
    target_boxes: np.ndarray,
    hot_spots: np.ndarray,
) -> World:
    """Assemble the derived arrays of a world from its parts.

    Generated and hand-made worlds both come through here, so they share one code path.

    Args:
        cfg: the validated options (size, sensor radius, v_max, no-fly margin).
        ground: ground height per column, int (X, Y), >= 1.
        solid_extra: solid voxels above ground (trunks, canopy, hand-placed blocks), bool (X, Y, Z).
        tree: columns holding a tree (for drawing), bool (X, Y).
        nofly_boxes: half-open (x0, x1, y0, y1) per no-fly zone, int (k, 4).
        target_boxes: half-open (x0, x1, y0, y1) per target zone, int (nz, 4).
        hot_spots: (x, y, z, amplitude) per heat source, float (h, 4).
    """
    X, Y, Z = cfg.size
    zs = np.arange(Z)
    solid = (zs[None, None, :] < ground[:, :, None]) | solid_extra
    pad = max(cfg.sensor_radius + 1, cfg.v_max)
    grid = np.full((X + 2 * pad, Y + 2 * pad, Z + 2 * pad), BOUND, dtype=np.uint8)
    nofly2d = np.zeros((X, Y), dtype=bool)
    for x0, x1, y0, y1 in nofly_boxes:
        nofly2d[x0:x1, y0:y1] = True
    column_bits = nofly2d * NOFLY | _dilate_xy(nofly2d, cfg.nofly_margin) * NOFLY_NEAR
    grid[pad : pad + X, pad : pad + Y, pad : pad + Z] = solid * SOLID | column_bits[:, :, None]
    strides = np.array([grid.shape[1] * grid.shape[2], grid.shape[2], 1], dtype=np.int64)
    base = int(pad * strides.sum())

    # Height above the highest solid voxel below (a running max along z, shifted by one).
    zs16 = zs.astype(np.int16)
    top = np.maximum.accumulate(np.where(solid, zs16, np.int16(-1)), axis=2)
    depth = np.empty((X, Y, Z), dtype=np.int16)
    depth[:, :, 0] = 0
    depth[:, :, 1:] = zs16[1:] - top[:, :, :-1] - 1

    zone_of, centres = _zones(target_boxes, top, (X, Y, Z))
    temperature = _temperature(cfg.size, hot_spots)
    feat = _features(depth, temperature, zone_of)

    q = cfg.sensor_radius  # the coverage grid's padding: the sensor window's half-width
    y2 = Y + 2 * q
    index_matrix = np.array(
        [[strides[0], Y * Z, y2], [strides[1], Z, 1], [1, 1, 0]], dtype=np.int64
    )
    index_offset = np.array([base, 0, q * y2 + q], dtype=np.int64)

    return World(
        size=(X, Y, Z),
        pad=pad,
        grid=grid,
        strides=strides,
        base=base,
        solid=solid,
        ground=ground.astype(np.int64),
        tree=tree.astype(bool),
        nofly_boxes=np.asarray(nofly_boxes, dtype=np.int64).reshape(-1, 4),
        target_boxes=np.asarray(target_boxes, dtype=np.int64).reshape(-1, 4),
        zone_of=zone_of,
        zone_centres=centres,
        temperature=temperature,
        depth=depth,
        depth_flat=depth.ravel(),
        features=feat,
        hot_spots=np.asarray(hot_spots, dtype=np.float64).reshape(-1, 4),
        nofly_mask=nofly2d,
        index_matrix=index_matrix,
        index_offset=index_offset,
        cov_pad=q,
    )


def _zones(
    target_boxes: np.ndarray, top: np.ndarray, size: tuple[int, int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Target-zone index per column (-1 outside) and each zone's centre above the surface."""
    X, Y, Z = size
    zone_of = np.full((X, Y), -1, dtype=np.int64)
    centres = np.zeros((len(target_boxes), 3))
    surface = top[:, :, -1] + 1  # first voxel above the highest solid of each column
    for k, (x0, x1, y0, y1) in enumerate(target_boxes):
        zone_of[x0:x1, y0:y1] = k
        cz = min(Z - 1, int(surface[x0:x1, y0:y1].max()))
        centres[k] = ((x0 + x1 - 1) / 2, (y0 + y1 - 1) / 2, cz)
    return zone_of, centres


def _features(depth: np.ndarray, temperature: np.ndarray, zone_of: np.ndarray) -> np.ndarray:
    """Per-voxel observation features ``[6, X*Y*Z]``: depth, temperature, its gradient, zone."""
    X, Y, Z = depth.shape
    grad = [_central_difference(temperature, axis) for axis in range(3)]
    gmax = max(float(np.abs(g).max()) for g in grad)
    scale = np.float32(1.0 / gmax if gmax > 0 else 0.0)
    columns = [
        np.minimum(depth, Z - 1).astype(np.float32) * np.float32(1.0 / (Z - 1)),
        temperature,
        *(g * scale for g in grad),
        np.broadcast_to((zone_of >= 0)[:, :, None], (X, Y, Z)).astype(np.float32),
    ]
    return np.stack([c.ravel() for c in columns])  # [6, X*Y*Z]: contiguous rows


def _dilate_xy(mask: np.ndarray, radius: int) -> np.ndarray:
    """Dilate a bool mask [X, Y, ...] by ``radius`` cells (Chebyshev) in x and y."""
    if radius <= 0:
        return mask.copy()
    X, Y = mask.shape[:2]
    padded = np.pad(mask, [(radius, radius), (radius, radius)] + [(0, 0)] * (mask.ndim - 2))
    out = np.zeros_like(mask)
    for dx in range(2 * radius + 1):
        rows = padded[dx : dx + X]
        for dy in range(2 * radius + 1):
            out |= rows[:, dy : dy + Y]
    return out


def _temperature(size: tuple[int, int, int], hot_spots: np.ndarray) -> np.ndarray:
    """Sum of Gaussian heat sources, cooling twice as fast with height; min-max to [0, 1]."""
    X, Y, Z = size
    T = np.zeros((X, Y, Z), dtype=np.float32)
    if len(hot_spots):
        sigma = max(X, Y) / 8.0
        gx, gy, gz = np.arange(X), np.arange(Y), np.arange(Z)
        for hx, hy, hz, amp in hot_spots:
            # Separable: exp(-(dx^2 + dy^2 + (2 dz)^2) / 2 sigma^2) as an outer product.
            ex = (amp * np.exp(-((gx - hx) ** 2) / (2 * sigma**2))).astype(np.float32)
            ey = np.exp(-((gy - hy) ** 2) / (2 * sigma**2)).astype(np.float32)
            ez = np.exp(-((2 * (gz - hz)) ** 2) / (2 * sigma**2)).astype(np.float32)
            T += (ex[:, None] * ey[None, :])[:, :, None] * ez[None, None, :]
    lo, hi = T.min(), T.max()
    if hi > lo:
        T -= lo
        T *= np.float32(1.0 / (hi - lo))
        return T
    return np.zeros_like(T)


def _central_difference(a: np.ndarray, axis: int) -> np.ndarray:
    """Gradient along ``axis`` as numpy.gradient computes it, in float32.

    Central differences inside, one-sided differences at the two ends.
    """
    a = np.moveaxis(a, axis, 0)
    g = np.empty_like(a)
    g[1:-1] = (a[2:] - a[:-2]) * np.float32(0.5)
    g[0] = a[1] - a[0]
    g[-1] = a[-1] - a[-2]
    return np.moveaxis(g, 0, axis)


def generate_world(cfg: ForestConfig, rng: np.random.Generator) -> World:
    """Procedural forest: smooth terrain, trees with 3x3 canopies, zones and hot spots.

    Every random draw comes from ``rng`` in a fixed order, so a seed fixes the world.
    """
    X, Y, Z = cfg.size
    zs = np.arange(Z)
    # Terrain: smoothed noise quantised to 1..gmax voxels of earth.
    gmax = max(1, Z // 5)
    noise = ndimage.gaussian_filter(rng.random((X, Y)), sigma=max(X, Y) / 10.0, mode="wrap")
    span = noise.max() - noise.min()
    norm = (noise - noise.min()) / span if span > 0 else np.zeros_like(noise)
    ground = 1 + np.minimum((norm * gmax).astype(np.int64), gmax - 1)

    # Trees: a trunk from the ground to `top`, and a 3x3 canopy on its two highest voxels.
    # The two highest layers of the world stay clear, so there is always a flight corridor.
    max_top = Z - 3
    tree = rng.random((X, Y)) < cfg.tree_density
    top = max_top - rng.integers(0, 3, size=(X, Y))
    tree &= top >= ground
    trunk = tree[:, :, None] & (zs >= ground[:, :, None]) & (zs <= top[:, :, None])
    crown_core = (
        (tree & (top - ground >= 1))[:, :, None]
        & (zs >= (top - 1)[:, :, None])
        & (zs <= top[:, :, None])
    )
    # Canopies only occur in the few layers trees can top out in: dilate just that slab.
    lo = max(0, max_top - 3)
    crown = np.zeros_like(crown_core)
    crown[:, :, lo : max_top + 1] = _dilate_xy(crown_core[:, :, lo : max_top + 1], 1)
    solid_extra = trunk | crown

    target_side = max(2, round(min(X, Y) / 6))
    nofly_side = max(2, round(min(X, Y) / 8))
    targets = _place_boxes(rng, (X, Y), cfg.n_target_zones, target_side, [], 0, "target")
    nofly = _place_boxes(
        rng, (X, Y), cfg.n_nofly_zones, nofly_side, targets, cfg.nofly_margin + 1, "no-fly"
    )
    hot = np.zeros((cfg.n_hot_spots, 4))
    if cfg.n_hot_spots:
        hx = rng.integers(0, X, size=cfg.n_hot_spots)
        hy = rng.integers(0, Y, size=cfg.n_hot_spots)
        hot[:, 0], hot[:, 1] = hx, hy
        hot[:, 2] = ground[hx, hy]
        hot[:, 3] = rng.uniform(0.5, 1.0, size=cfg.n_hot_spots)
    return build_world(
        cfg,
        ground,
        solid_extra,
        tree,
        np.array(nofly, dtype=np.int64).reshape(-1, 4),
        np.array(targets, dtype=np.int64).reshape(-1, 4),
        hot,
    )


def _place_boxes(
    rng: np.random.Generator,
    extent: tuple[int, int],
    n: int,
    side: int,
    avoid: list[tuple[int, int, int, int]],
    gap: int,
    what: str,
) -> list[tuple[int, int, int, int]]:
    """Rejection-sample ``n`` square boxes, apart from each other and ``gap`` from ``avoid``."""
    X, Y = extent
    placed: list[tuple[int, int, int, int]] = []
    tries = 200 * max(n, 1)
    # All candidate corners in two draws; the rejection loop itself is plain Python.
    xs = rng.integers(0, X - side + 1, size=tries).tolist()
    ys = rng.integers(0, Y - side + 1, size=tries).tolist()
    for x0, y0 in zip(xs, ys, strict=True):
        if len(placed) == n:
            break
        box = (x0, x0 + side, y0, y0 + side)
        if all(_apart(box, b, gap) for b in avoid) and all(_apart(box, b, 1) for b in placed):
            placed.append(box)
    if len(placed) < n:
        raise ConfigError(
            f"could not place {n} {what} zones of side {side} in a {X}x{Y} world; "
            f"use a larger size or fewer {what} zones"
        )
    return placed


def _apart(a: tuple[int, int, int, int], b: tuple[int, int, int, int], gap: int) -> bool:
    return a[1] + gap <= b[0] or b[1] + gap <= a[0] or a[3] + gap <= b[2] or b[3] + gap <= a[2]


def spawn(
    world: World, n_agents: int, n_obstacles: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distinct free start cells for agents and obstacles, and obstacle headings.

    Agents start clear of solids and the no-fly margin, at least one cell above the surface.
    Obstacles patrol horizontally (headings x+, x-, y+, y-).

    Returns:
        (agent positions [n, 3], obstacle positions [m, 3], obstacle headings [m]).
    """
    X, Y, Z = world.size
    ok = world.free_cells() & (world.depth >= 1)
    cells = np.flatnonzero(ok)
    need = n_agents + n_obstacles
    if len(cells) < need:
        raise ConfigError(
            f"only {len(cells)} free cells for {n_agents} agents and {n_obstacles} obstacles; "
            "use a larger size, fewer agents or obstacles, or a lower tree_density"
        )
    # Distinct draws: oversample with replacement and keep first occurrences (much cheaper than
    # a permutation of every free cell); fall back to an exact choice if too few are distinct.
    draws = rng.integers(0, len(cells), size=2 * need + 8)
    _, first = np.unique(draws, return_index=True)
    picked = draws[np.sort(first)][:need]
    if len(picked) < need:
        picked = rng.choice(len(cells), size=need, replace=False)
    pick = cells[picked]
    pos = np.stack(np.unravel_index(pick, (X, Y, Z)), axis=1).astype(np.int64)
    headings = rng.integers(0, 4, size=n_obstacles).astype(np.int64)
    return pos[:n_agents], pos[n_agents:], headings
