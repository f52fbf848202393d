"""Figures of a run, drawn from the files in its run directory.

They never read live objects, so ``qnm-hw report --run DIR`` can redraw everything later.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # no display; must precede pyplot
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from qnm_hw.core.atomic import write_atomic  # noqa: E402


def read_csv(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Columns of a metrics CSV as float arrays (non-numeric cells become NaN)."""
    path = Path(path)
    if not path.is_file():
        return {}
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    cols: dict[str, np.ndarray] = {}
    for key in rows[0] if rows else []:
        vals = []
        for row in rows:
            try:
                vals.append(float(row[key]))
            except (TypeError, ValueError):
                vals.append(np.nan)
        cols[key] = np.array(vals)
    return cols


def save_figure(fig: Any, path: str | os.PathLike[str]) -> Path:
    """Save a figure as PNG atomically and close it."""
    out = write_atomic(path, lambda p: fig.savefig(p, format="png", dpi=110, bbox_inches="tight"))
    plt.close(fig)
    return out


def line_plot(
    x: np.ndarray,
    series: dict[str, np.ndarray],
    *,
    title: str,
    ylabel: str,
    path: str | os.PathLike[str],
    hline: tuple[float, str] | None = None,
    xlabel: str = "episode",
) -> Path:
    """One panel with a line per series, optional horizontal reference line."""
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for label, y in series.items():
        ax.plot(x, y, marker="o", markersize=3, label=label)
    if hline is not None:
        ax.axhline(hline[0], color="red", linestyle="--", label=hline[1])
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    if len(series) > 1 or hline is not None:
        ax.legend(fontsize=8)
    return save_figure(fig, path)


def spike_raster(raster: np.ndarray, dt: float, path: str | os.PathLike[str], title: str) -> Path:
    """Raster of one decision window: raster [steps, neurons] of 0/1 spikes."""
    steps, neurons = raster.shape
    t_idx, n_idx = np.nonzero(raster)
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.scatter(t_idx * dt * 1e3, n_idx, s=4, marker="|", color="black")
    ax.set_xlim(0, steps * dt * 1e3)
    ax.set_ylim(-0.5, neurons - 0.5)
    ax.set_xlabel("time in decision window (ms)")
    ax.set_ylabel("hidden neuron")
    ax.set_title(title)
    return save_figure(fig, path)
