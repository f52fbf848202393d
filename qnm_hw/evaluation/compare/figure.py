"""The comparative figure: one panel per metric (as the paper's comparative-performance figure).

Each panel shows, per algorithm, the IQM with its 95% bootstrap CI as a bar with error bar and
every run as a dot (rliable's interval-estimate style, with the raw runs kept visible); the
reference algorithm is highlighted and the panel title says which direction is better.

A metric marked ``log_axis`` (latency: 0.1 ms for a small MLP, 15 ms for the hybrid; modelled
energy likewise) is drawn on a log axis, without bars (a bar from zero has no length on a log
axis), so the small values stay readable; its title says so. An algorithm without the metric
(the reference rows have no network to time or model) reads "n/a" in its own row.
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

from qnm_hw.evaluation.plots import plt, save_figure

#: Characters per line of a panel title: longer labels wrap instead of running into the next
#: panel's title.
TITLE_WIDTH = 34


def comparison_figure(result: dict[str, Any], path: str | Path) -> Path:
    """Draw ``result`` (:func:`~qnm_hw.evaluation.compare.runner.analyse` output) as PNG + PDF."""
    metrics, algos, ref = result["metrics"], result["algos"], result["reference"]
    cols = min(4, len(metrics))
    rows = math.ceil(len(metrics) / cols)
    fig, axes = plt.subplots(
        rows,
        cols,
        figsize=(3.6 * cols, 0.45 * len(algos) * rows + 1.6 * rows),
        squeeze=False,
        layout="constrained",
    )
    y = np.arange(len(algos))
    for ax, m in zip(axes.flat, metrics, strict=False):
        log = bool(m.get("log_axis"))
        for i, algo in enumerate(algos):
            s = result["summaries"][m["key"]][algo]
            color = "tab:red" if algo == ref else "tab:blue"
            if s is None:
                ax.text(
                    0.5,
                    i,
                    "n/a",
                    ha="center",
                    va="center",
                    transform=ax.get_yaxis_transform(),
                    color="0.5",
                    fontsize=8,
                )
                continue
            lo, hi = s["iqm_ci"]
            if not log:
                ax.barh(i, s["iqm"], color=color, alpha=0.35, height=0.6)
            ax.errorbar(
                s["iqm"],
                i,
                xerr=[[s["iqm"] - lo], [hi - s["iqm"]]],
                fmt="o",
                color=color,
                capsize=3,
                ms=4,
            )
            vals = np.asarray(result["values"][algo][m["key"]], dtype=float)
            vals = vals[np.isfinite(vals)]
            jitter = np.linspace(-0.18, 0.18, len(vals)) if len(vals) > 1 else np.zeros(len(vals))
            ax.plot(vals, i + jitter, ".", color="0.25", ms=3)
        arrow = "higher is better" if m["higher_is_better"] else "lower is better"
        if log:
            _log_axis(ax)
            arrow += ", log axis"
        ax.set_title(f"{textwrap.fill(m['label'], TITLE_WIDTH)}\n({arrow})", fontsize=9)
        ax.set_yticks(y, algos, fontsize=8)
        ax.set_ylim(len(algos) - 0.5, -0.5)  # every row shown (n/a rows too), first on top
        ax.tick_params(axis="x", labelsize=7)
        ax.grid(axis="x", alpha=0.3)
    for ax in list(axes.flat)[len(metrics) :]:
        ax.axis("off")
    fig.suptitle(
        f"IQM and 95% bootstrap CI over {result['seeds']} runs (dots: runs); reference {ref}",
        fontsize=10,
    )
    return save_figure(fig, path)


def _log_axis(ax: Any) -> None:
    """A log x axis whose labelled ticks fit its range.

    Matplotlib labels only whole decades, so a range within one decade (the modelled energies)
    reads one label or none: there, three ticks spread evenly over the range instead.
    """
    ax.set_xscale("log")
    lo, hi = ax.get_xlim()
    decades = math.log10(hi / lo) if lo > 0 and hi > lo else 0.0
    if decades < 1:
        ticks = [float(f"{v:.2g}") for v in np.geomspace(lo, hi, 5)[1:-1]]
        ax.set_xticks(ticks, [tick_label(v) for v in ticks])
        ax.set_xlim(lo, hi)
    else:
        subs = (1.0,) if decades > 4 else (1.0, 2.0, 5.0)
        ax.xaxis.set_major_locator(LogLocator(base=10, subs=subs))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _pos: tick_label(v)))
    ax.xaxis.set_minor_locator(LogLocator(base=10, subs="auto"))
    ax.xaxis.set_minor_formatter(NullFormatter())


def tick_label(value: float) -> str:
    r"""A log axis' tick: plain from 0.01 to 1000 (``0.2``, ``50``), else ``$2\times10^{-7}$``."""
    if value <= 0 or not math.isfinite(value):
        return ""
    if 1e-2 <= value < 1e3:
        return f"{value:g}"
    exponent = math.floor(math.log10(value))
    mantissa = round(value / 10**exponent, 3)
    if mantissa == 10:  # 9.9996e-8 rounds to 10 x 10^-8: write 10^-7
        mantissa, exponent = 1.0, exponent + 1
    head = "" if mantissa == 1 else f"{mantissa:g}\\times"
    return f"${head}10^{{{exponent}}}$"
