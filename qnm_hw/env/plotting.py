"""Figures of the paper's kind: agent trajectories and a coverage heatmap (PNG and PDF).

Both use matplotlib's object API on the Agg canvas (no pyplot global state, no display) and
write through :func:`qnm_hw.core.figures.save_figure_files` (a 300-dpi PNG and a PDF beside
it, each atomic), so a reader never sees half a file.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from qnm_hw.core.errors import ValidationError
from qnm_hw.core.figures import save_figure_files
from qnm_hw.env.world import World


def _world(env_or_world: Any) -> World:
    if isinstance(env_or_world, World):
        return env_or_world
    world = getattr(getattr(env_or_world, "unwrapped", env_or_world), "world", None)
    if not isinstance(world, World):
        raise ValidationError(
            "plotting needs a forest_uav_v0 env that has been reset, or its World "
            f"(env.unwrapped.world); got {type(env_or_world).__name__}"
        )
    return world


# Map colours, kept apart from the agents' tab10 colours (C0..C9), so a target outline is
# never mistaken for an agent's path.
CANOPY, NOFLY, TARGET = "#9fc89f", "#e59a9a", "black"


def _background(ax: Any, world: World) -> list[Any]:
    """Trees, no-fly zones and target zones under the data; returns their legend handles."""
    X, Y, _ = world.size
    layer = np.zeros((Y, X))
    layer[world.canopy_mask.T] = 1.0
    layer[world.nofly_mask.T] = 2.0
    cmap = ListedColormap(["#f4efe1", CANOPY, NOFLY])
    ax.imshow(
        layer, origin="lower", cmap=cmap, vmin=0, vmax=2, extent=(-0.5, X - 0.5, -0.5, Y - 0.5)
    )
    _target_outlines(ax, world, TARGET)
    return [
        Patch(fc=CANOPY, label="tree canopy"),
        Patch(fc=NOFLY, label="no-fly zone"),
        Patch(fill=False, ec=TARGET, ls="--", lw=1.5, label="target zone"),
    ]


def _target_outlines(ax: Any, world: World, colour: str) -> None:
    for x0, x1, y0, y1 in world.target_boxes:
        ax.add_patch(
            Rectangle(
                (x0 - 0.5, y0 - 0.5), x1 - x0, y1 - y0, fill=False, ec=colour, lw=1.5, ls="--"
            )
        )


def _save(fig: Figure, path: str | os.PathLike[str]) -> Path:
    FigureCanvasAgg(fig)
    return save_figure_files(fig, path)


def plot_trajectories(
    positions: np.ndarray, env_or_world: Any, path: str | os.PathLike[str], title: str | None = None
) -> Path:
    """Draw each agent's path over the map (top view) and write a PNG.

    Args:
        positions: agent positions over time, shape [T, n_agents, 3] (e.g. ``env.trajectory()``).
        env_or_world: a reset ``forest_uav_v0`` env or its :class:`World`.
        path: where to write the PNG.
        title: figure title; defaults to the paper's caption style.

    Returns:
        The path written.
    """
    world = _world(env_or_world)
    pos = np.asarray(positions)
    if (
        pos.ndim != 3
        or pos.shape[2] != 3
        or pos.shape[0] < 1
        or not np.issubdtype(pos.dtype, np.number)
    ):
        raise ValidationError(
            f"positions must be a numeric array of shape [T, n_agents, 3], got shape {pos.shape}"
        )
    if not np.isfinite(pos).all():
        raise ValidationError("positions contain NaN or infinity; pass recorded cell positions")
    T, n, _ = pos.shape
    X, Y, _ = world.size
    fig = Figure(figsize=(6.4, 6.0))
    ax = fig.add_subplot()
    handles = _background(ax, world)
    cmap = [f"C{i % 10}" for i in range(n)]
    for i in range(n):
        ax.plot(pos[:, i, 0], pos[:, i, 1], "-", color=cmap[i], lw=1.4, label=f"uav_{i}")
        ax.plot(pos[0, i, 0], pos[0, i, 1], "o", color=cmap[i], ms=5)
        ax.plot(pos[-1, i, 0], pos[-1, i, 1], "s", color=cmap[i], ms=5)
    handles += [
        Line2D([], [], ls="", marker="o", color="0.3", ms=5, label="start"),
        Line2D([], [], ls="", marker="s", color="0.3", ms=5, label="end"),
    ]
    ax.set_xlim(-0.5, X - 0.5)
    ax.set_ylim(-0.5, Y - 0.5)
    ax.set_xlabel("x (cell)")
    ax.set_ylabel("y (cell)")
    ax.set_title(
        title or rf"Trajectories of {n} agents over {T - 1} timesteps (${X} \times {Y}$ grid)"
    )
    agents = ax.get_legend_handles_labels()[0] if n <= 12 else []
    ax.legend(handles=[*agents, *handles], loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def plot_coverage_heatmap(
    coverage_counts: np.ndarray,
    env_or_world: Any,
    path: str | os.PathLike[str],
    title: str | None = None,
) -> Path:
    """Draw how often each ground cell was in a sensor footprint and write a PNG.

    The counts are what coverage counts (``env.footprint_counts``): a cell with a count is
    covered. Cells never covered are drawn grey, so "covered once" and "never" differ.

    Args:
        coverage_counts: footprint counts per ground cell, shape [X, Y], >= 0.
        env_or_world: a reset ``forest_uav_v0`` env or its :class:`World`.
        path: where to write the PNG.
        title: figure title.

    Returns:
        The path written.
    """
    world = _world(env_or_world)
    counts = np.asarray(coverage_counts)
    X, Y, _ = world.size
    if counts.shape != (X, Y) or not np.issubdtype(counts.dtype, np.number):
        raise ValidationError(
            f"coverage_counts must be a numeric array of shape {(X, Y)} (the world's X, Y), "
            f"got shape {counts.shape}"
        )
    if not np.isfinite(counts).all() or (counts < 0).any():
        raise ValidationError("coverage_counts must be finite and >= 0")
    fig = Figure(figsize=(7.6, 5.6))
    ax = fig.add_subplot()
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="#d0d0d0")
    shown = np.ma.masked_where(counts.T == 0, counts.T)
    im = ax.imshow(
        shown,
        origin="lower",
        cmap=cmap,
        vmin=1,
        vmax=max(1, int(counts.max())),
        extent=(-0.5, X - 0.5, -0.5, Y - 0.5),
    )
    for x0, x1, y0, y1 in world.nofly_boxes:
        ax.add_patch(
            Rectangle(
                (x0 - 0.5, y0 - 0.5), x1 - x0, y1 - y0, fc=NOFLY, ec="red", lw=1.2, hatch="//"
            )
        )
    _target_outlines(ax, world, "magenta")
    fig.colorbar(im, ax=ax, label="agent-steps with the cell in a sensor footprint")
    covered = int((counts > 0).sum())
    coverable = int((~world.nofly_mask).sum())
    ax.legend(
        handles=[
            Patch(fc="#d0d0d0", ec="0.4", label="never covered"),
            Patch(fc=NOFLY, ec="red", hatch="//", label="no-fly zone (not coverable)"),
            Patch(fill=False, ec="magenta", ls="--", lw=1.5, label="target zone"),
        ],
        loc="upper left",
        bbox_to_anchor=(0.0, -0.1),
        ncol=3,
        fontsize=7,
    )
    ax.set_xlabel("x (cell)")
    ax.set_ylabel("y (cell)")
    ax.set_title(
        title or f"Sensor-footprint coverage: {covered} of {coverable} coverable cells covered"
    )
    fig.tight_layout()
    return _save(fig, path)
