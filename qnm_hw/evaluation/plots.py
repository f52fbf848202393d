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


def plot_causal_graph(graph: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """Draw causes on the left, z in the middle, a on the right; edge width = weight."""
    causes = [n for n in graph["nodes"] if n not in ("z", "a")]
    pos = {name: (0.0, 1.0 - i / max(1, len(causes) - 1)) for i, name in enumerate(causes)}
    pos["z"], pos["a"] = (1.0, 0.75), (2.0, 0.5)
    wmax = max([e["weight"] for e in graph["edges"]] + [1e-9])
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for e in graph["edges"]:
        (x0, y0), (x1, y1) = pos[e["source"]], pos[e["target"]]
        w = e["weight"] / wmax
        ax.annotate(
            "",
            xy=(x1, y1),
            xytext=(x0, y0),
            arrowprops={
                "arrowstyle": "->",
                "lw": 0.3 + 4 * w,
                "alpha": 0.25 + 0.75 * w,
                "color": "tab:red" if e["target"] == "a" else "tab:blue",
            },
        )
    for name, (x, y) in pos.items():
        ax.text(
            x,
            y,
            name,
            ha="center",
            va="center",
            fontsize=8,
            bbox={"boxstyle": "round", "fc": "white", "ec": "gray"},
        )
    ax.set_xlim(-0.5, 2.4)
    ax.set_ylim(-0.1, 1.1)
    ax.axis("off")
    ax.set_title("Causal decision graph (edge width = effect of intervention)")
    return save_figure(fig, path)
