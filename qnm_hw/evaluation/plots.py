r"""Figures of a run, drawn from the files in its run directory.

They never read live objects, so ``qnm-hw report --run DIR`` can redraw everything later.
Each is written as a 300-dpi PNG with a PDF beside it (:mod:`qnm_hw.core.figures`); episode
axes carry integer ticks; maths is matplotlib's mathtext (``$\pi_{\mathrm{prior}}$``).
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # no display; must precede pyplot
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from qnm_hw.core.atomic import read_text_regular  # noqa: E402
from qnm_hw.core.figures import save_figure_files  # noqa: E402

#: Largest metrics CSV read (a paper run's metrics.csv is well under 1 MiB).
MAX_CSV_BYTES = 256 << 20


def read_csv(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Columns of a metrics CSV as float arrays (non-numeric cells become NaN)."""
    path = Path(path)
    if not path.is_file():
        return {}
    text = read_text_regular(path, MAX_CSV_BYTES, "metrics file")
    rows = list(csv.DictReader(io.StringIO(text, newline="")))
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
    """Save a figure as the PNG ``path`` and a PDF beside it, atomically, and close it."""
    try:
        return save_figure_files(fig, path)
    finally:
        plt.close(fig)


def line_plot(
    x: np.ndarray,
    series: dict[str, np.ndarray],
    *,
    title: str,
    ylabel: str,
    path: str | os.PathLike[str],
    **options: Any,
) -> Path:
    """:func:`line_figure` written as the PNG ``path`` and a PDF beside it."""
    return save_figure(line_figure(x, series, title=title, ylabel=ylabel, **options), path)


#: Series longer than this are drawn faint per point with a trailing mean over
#: :data:`SMOOTH_WINDOW` points on top (200 paper episodes as markers hide the trend).
SMOOTH_ABOVE = 60
#: Points in the trailing mean of a long series.
SMOOTH_WINDOW = 10


def trailing_mean(y: np.ndarray, window: int) -> np.ndarray:
    """Mean of the last ``window`` finite points up to each point (fewer at the start).

    NaN where none of them is finite (e.g. an episode with no decision of the network).
    """
    if len(y) == 0:
        return np.asarray(y, dtype=float)
    finite = np.isfinite(y)
    sums = np.convolve(np.where(finite, y, 0.0), np.ones(window))[: len(y)]
    counts = np.convolve(finite.astype(float), np.ones(window))[: len(y)]
    return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def _smoothed(x: np.ndarray, y: np.ndarray, span: tuple[float, float, str] | None) -> np.ndarray:
    """The trailing mean of ``y``, restarted after ``span`` (a mean never mixes the regimes)."""
    if span is None:
        return trailing_mean(y, SMOOTH_WINDOW)
    inside = x <= span[1]
    out = np.empty(len(y))
    out[inside] = trailing_mean(y[inside], SMOOTH_WINDOW)
    out[~inside] = trailing_mean(y[~inside], SMOOTH_WINDOW)
    return out


def line_figure(
    x: np.ndarray,
    series: dict[str, np.ndarray],
    *,
    title: str,
    ylabel: str,
    hline: tuple[float, str] | None = None,
    xlabel: str = "episode",
    bands: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
    integer_x: bool = True,
    span: tuple[float, float, str] | None = None,
) -> Any:
    """One panel with a line per series, optional horizontal reference line (a Figure).

    ``bands`` maps a series' label to its (low, high) interval, drawn as a shaded band.
    ``span`` = (first x, last x, label) shades that stretch of the x axis (e.g. the
    demonstration episodes). A series of more than :data:`SMOOTH_ABOVE` points is drawn
    thin and faint without markers, its trailing mean over :data:`SMOOTH_WINDOW` points bold
    on top under the series' label (the legend's title says so); shorter ones are drawn as
    given, with markers. ``integer_x``: the x axis counts something (episodes): its ticks
    are integers. Labels and the title may hold mathtext (``$...$``). More than three legend
    entries go beside the panel, where they hide no line.
    """
    smooth = len(x) > SMOOTH_ABOVE
    entries = len(series) + (hline is not None) + len(bands or {}) + (span is not None)
    beside = entries > 3  # the legend beside the panel: inside, it would hide lines
    fig, ax = plt.subplots(figsize=(8.6 if beside else 6, 3.6), layout="constrained")
    if span is not None:
        ax.axvspan(span[0] - 0.5, span[1] + 0.5, color="0.85", zorder=0, label=span[2])
    for label, y in series.items():
        if smooth:
            (line,) = ax.plot(x, y, linewidth=0.7, alpha=0.35)
            ax.plot(x, _smoothed(x, y, span), color=line.get_color(), label=label)
        else:
            (line,) = ax.plot(x, y, marker="o", markersize=3, label=label)
        if bands and label in bands:
            lo, hi = bands[label]
            ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2, label="95% CI")
    if hline is not None:
        ax.axhline(hline[0], color="red", linestyle="--", label=hline[1])
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if integer_x:
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.grid(alpha=0.3)
    legend: dict[str, Any] = {"fontsize": 8, "title_fontsize": 7}
    if smooth:
        legend["title"] = f"bold: mean of the last {SMOOTH_WINDOW}; faint: each"
    if beside:
        ax.legend(loc="center left", bbox_to_anchor=(1.02, 0.5), **legend)
    elif entries > 1 or smooth:
        ax.legend(**legend)
    return fig


def spike_raster(
    raster: np.ndarray,
    dt: float,
    path: str | os.PathLike[str],
    title: str,
    out_counts: np.ndarray | None = None,
    executed: int | None = None,
    action_names: tuple[str, ...] = (),
    q_values: np.ndarray | None = None,
) -> Path:
    """One decision window: hidden-layer raster, and the output layer's spike counts.

    Args:
        raster: ``[steps, neurons]`` 0/1 hidden spikes.
        dt: Simulator step (s).
        path: PNG to write.
        title: Figure title.
        out_counts: ``[n_actions]`` output spikes over the same window, per action (the sum
            over that action's readout population).
        executed: The action the agent then executed (after the guard and fusion).
        action_names: Names of the actions, in output-neuron order.
        q_values: ``[n_actions]`` the decoded Q-values (scale x counts + offset); the
            network's decision is their argmax. Without them, the argmax of the counts.
    """
    steps, neurons = raster.shape
    t_idx, n_idx = np.nonzero(raster)
    panels = 2 if out_counts is not None else 1
    width = 6 + 3.4 * (panels - 1)
    fig, axes = plt.subplots(
        1, panels, figsize=(width, 3.8), squeeze=False, width_ratios=[2, 1][:panels]
    )
    ax = axes[0, 0]
    ax.scatter(t_idx * dt * 1e3, n_idx, s=4, marker="|", color="black")
    ax.set_xlim(0, steps * dt * 1e3)
    ax.set_ylim(-0.5, neurons - 0.5)
    ax.set_xlabel("time in decision window (ms)")
    ax.set_ylabel("hidden neuron")
    ax.set_title(f"hidden layer: {int(raster.sum())} spikes", fontsize=9)
    if out_counts is not None:
        counts = np.asarray(out_counts)
        names = list(action_names) or [str(i) for i in range(len(counts))]
        # The network's decision: argmax of the decoded Q-values (ties: lowest index).
        basis = np.asarray(q_values) if q_values is not None else counts
        chosen = int(np.argmax(basis))
        tie = int((basis == basis[chosen]).sum()) > 1
        colours = ["tab:orange" if i == chosen else "0.6" for i in range(len(counts))]
        out_ax = axes[0, 1]
        out_ax.barh(range(len(counts)), counts, color=colours)
        out_ax.set_yticks(range(len(counts)), names, fontsize=8)
        out_ax.invert_yaxis()
        out_ax.set_xlabel("output spikes in the window")
        out_ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        note = f"network's choice: {names[chosen]}" + (" (tie: first)" if tie else "")
        if executed is not None:
            note += f"\nexecuted: {names[int(executed)]}"
            if int(executed) != chosen:
                note += " (guard/fusion changed it)"
        out_ax.set_title(f"output layer: spikes per action\n{note}", fontsize=9)
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)


#: Edges lighter than this carry no number (they would only clutter the figure).
LABEL_MIN_WEIGHT = 0.05


def plot_causal_graph(graph: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """Draw causes on the left, z in the middle, a on the right; edge width = weight.

    Blue edges end at the plan z, red ones at the action a; each edge of weight at least
    :data:`LABEL_MIN_WEIGHT` carries its weight, the mean total-variation distance that the
    intervention on its source moved its target's distribution by.
    """
    causes = [n for n in graph["nodes"] if n not in ("z", "a")]
    pos = {name: (0.0, 1.0 - i / max(1, len(causes) - 1)) for i, name in enumerate(causes)}
    # z above the causes' row: no edge from a cause to a runs under z's box.
    pos["z"], pos["a"] = (1.0, 1.15), (2.0, 0.5)
    wmax = max([e["weight"] for e in graph["edges"]] + [1e-9])
    fig, ax = plt.subplots(figsize=(8, 5))
    for e in graph["edges"]:
        (x0, y0), (x1, y1) = pos[e["source"]], pos[e["target"]]
        if e["weight"] >= LABEL_MIN_WEIGHT:
            # At the edge's midpoint: the edges to z put theirs in one column (x = 0.5), those
            # to a in another (x = 1), each 1/(2 (causes - 1)) apart, so none covers another.
            colour = "tab:red" if e["target"] == "a" else "tab:blue"
            ax.text(
                (x0 + x1) / 2,
                (y0 + y1) / 2,
                f"{e['weight']:.2f}",
                fontsize=7,
                color=colour,
                ha="center",
                va="center",
                bbox={"boxstyle": "round,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.9},
                zorder=5,
            )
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
    labels = {"z": "$z$ (quantum plan)", "a": "$a$ (action)"}
    for name, (x, y) in pos.items():
        ax.text(
            x,
            y,
            labels.get(name, name.replace("_", " ")),
            ha="center",
            va="center",
            fontsize=8,
            bbox={"boxstyle": "round", "fc": "white", "ec": "gray"},
        )
    ax.set_xlim(-0.5, 2.5)
    ax.set_ylim(-0.1, 1.25)
    ax.axis("off")
    ax.legend(
        handles=[
            Line2D([], [], color="tab:blue", lw=2, label="effect on the plan $z$"),
            Line2D([], [], color="tab:red", lw=2, label="effect on the action $a$"),
        ],
        loc="lower right",
        fontsize=8,
        title=rf"numbers: mean TVD ($\geq {LABEL_MIN_WEIGHT}$)",
        title_fontsize=7,
    )
    ax.set_title(
        "Causal decision graph: width and number = how far intervening on the source\n"
        "moves the target's distribution (total-variation distance)",
        fontsize=10,
    )
    return save_figure(fig, path)
