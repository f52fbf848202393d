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
from pathlib import Path
from typing import Any

import numpy as np

from qnm_hw.evaluation.plots import plt, save_figure


def comparison_figure(result: dict[str, Any], path: str | Path) -> Path:
    """Draw ``result`` (:func:`~qnm_hw.evaluation.compare.runner.analyse` output) as a PNG."""
    metrics, algos, ref = result["metrics"], result["algos"], result["reference"]
    cols = min(4, len(metrics))
    rows = math.ceil(len(metrics) / cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(3.6 * cols, 0.45 * len(algos) * rows + 1.6 * rows), squeeze=False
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
            ax.set_xscale("log")
            arrow += ", log axis"
        ax.set_title(f"{m['label']}\n({arrow})", fontsize=9)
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
    fig.tight_layout()
    return save_figure(fig, path)
