"""``robustness.json``, ``robustness.md`` and ``robustness.png`` of a robustness evaluation.

The JSON holds every number (each condition's episodes, summaries with their paired
intervals, the reason of every condition without numbers); the Markdown and the figure are
drawn from it alone, so they can be redrawn from the file.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from qnm_hw.core.atomic import write_bytes_atomic, write_json_atomic
from qnm_hw.core.config import RunConfig
from qnm_hw.core.provenance import library_versions, source_commit
from qnm_hw.evaluation.plots import plt, save_figure
from qnm_hw.evaluation.robustness.evaluate import ConditionRows
from qnm_hw.evaluation.robustness.metrics import MEASURES, interval, summarise
from qnm_hw.evaluation.robustness.perturbations import Sweep

#: Version of robustness.json's layout.
FORMAT = 1


def _condition(rows: ConditionRows, nominal: ConditionRows, reps: int, seed: int) -> dict:
    c = rows.condition
    assert c is not None
    out: dict[str, Any] = {
        "label": c.label,
        "strength": c.strength,
        "perturbations": [p.model_dump(mode="json") for p in c.perturbations],
        "status": rows.status,
        "reason": rows.reason,
        "episodes": rows.rows,
    }
    if rows.status == "ok":
        out["summary"] = summarise([rows.rows], [nominal.rows], reps=reps, seed=seed)
    return out


def robustness_result(
    run_dir: str | Path,
    config: RunConfig,
    nominal: ConditionRows,
    sweeps: list[Sweep],
    rows: list[list[ConditionRows]],
    *,
    specs: list[str] | None = None,
    reps: int = 2000,
    seed: int = 0,
) -> dict[str, Any]:
    """The JSON-able result of :func:`~.evaluate.evaluate_robustness`'s output.

    ``specs`` are the SPECs the sweeps were parsed from (kept, so a comparison knows whether
    a saved evaluation is the one it asks for).
    """
    return {
        "format": FORMAT,
        "specs": specs if specs is not None else [sw.label for sw in sweeps],
        "run": str(run_dir),
        "algo": config.algo,
        "seed": config.seed,
        "episodes": config.train.eval_episodes,
        "backends": {"quantum": config.quantum.backend, "neuro": config.neuro.backend},
        "nominal": {
            "episodes": nominal.rows,
            "summary": {
                k: interval([r[k] for r in nominal.rows], reps=reps, seed=seed)
                for k, _, _ in MEASURES
            },
        },
        "sweeps": [
            {
                "label": sw.label,
                "unit": sw.unit,
                "nominal_strength": sw.nominal,
                "conditions": [_condition(r, nominal, reps, seed) for r in sweep_rows],
            }
            for sw, sweep_rows in zip(sweeps, rows, strict=True)
        ],
        "bootstrap": {
            "reps": reps,
            "seed": seed,
            "confidence": 0.95,
            "method": "percentile bootstrap of the mean over evaluation episodes (seeds as "
            "strata); drops resample the nominal/perturbed pairs of the same episode seed",
        },
        "provenance": {**source_commit(), "library_versions": library_versions()},
    }


def _fmt(s: dict[str, Any] | None) -> str:
    if s is None or s.get("mean") is None:
        return "n/a"
    lo, hi = s["ci"]
    return f"{s['mean']:.3g} [{lo:.3g}, {hi:.3g}]"


def robustness_markdown(result: dict[str, Any]) -> str:
    """``robustness.md``: nominal, then every condition against it, reasons where none."""
    nom = result["nominal"]["summary"]
    lines = [
        f"# Robustness of {result['algo']} (run {result['run']})",
        "",
        f"Each condition: {result['episodes']} greedy evaluation episodes of the run's newest "
        "checkpoint on the same episode seeds as nominal (matched pairs), with quantum "
        f"backend {result['backends']['quantum']} and neuromorphic backend "
        f"{result['backends']['neuro']} unless the condition perturbs them. Values are means "
        "over episodes with 95% bootstrap intervals; drops are paired (nominal minus "
        "perturbed return and coverage, perturbed minus nominal violation rate: positive is "
        "worse). Policy Deviation is the mean total-variation distance between the nominal "
        "twin's and the perturbed policy's decision on the same states (the disagreement "
        "rate for a deterministic policy).",
        "",
        "## Nominal",
        "",
        "| return | coverage | violation rate |",
        "| --- | --- | --- |",
        f"| {_fmt(nom['return'])} | {_fmt(nom['coverage'])} | {_fmt(nom['violation_rate'])} |",
        "",
        "## Under perturbation",
        "",
        "| condition | return | return drop | coverage | violation rate | violation increase "
        "| Policy Deviation |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for sw in result["sweeps"]:
        for c in sw["conditions"]:
            if c["status"] != "ok":
                lines.append(f"| {c['label']} | {c['status']}: {c['reason']} | | | | | |")
                continue
            s = c["summary"]
            cells = [s["return"], s["return_drop"], s["coverage"], s["violation_rate"]]
            cells += [s["violation_rate_increase"], s["policy_deviation"]]
            lines.append(f"| {c['label']} | " + " | ".join(_fmt(x) for x in cells) + " |")
    lines += ["", "![robustness](robustness.png)", ""]
    return "\n".join(lines)


_PANELS = (
    ("return", "return"),
    ("violation_rate", "violation rate"),
    ("policy_deviation", "Policy Deviation"),
)


def _curve(points: list[tuple[float, dict[str, Any]]]) -> tuple[list, list, list]:
    """x, mean and ``[below, above]`` error bars of ``(strength, interval)`` points."""
    xs, ys, below, above = [], [], [], []
    for x, s in points:
        y = s["mean"] if s["mean"] is not None else math.nan
        lo, hi = (v if v is not None else y for v in s["ci"])
        xs.append(x)
        ys.append(y)
        below.append(y - lo)
        above.append(hi - y)
    return xs, ys, [below, above]


def robustness_figure(result: dict[str, Any], path: str | Path) -> Path:
    """Return, violation rate and Policy Deviation against strength, one curve per sweep.

    One row of three panels per unit of strength (the sweeps measured in probabilities share
    a row, obs-noise's sigma has its own...), so every x axis is in one unit. Each curve starts
    at the sweep's nominal strength with the nominal value; error bars are the 95% intervals.
    Sweeps without numbers (not applicable or available) are named in the title instead.
    """
    nom = result["nominal"]["summary"]
    rows: dict[str, list[tuple[dict, list[dict]]]] = {}
    missing = []
    for sw in result["sweeps"]:
        ok = [c for c in sw["conditions"] if c["status"] == "ok"]
        if ok:
            rows.setdefault(sw["unit"], []).append((sw, ok))
        else:
            missing.append(sw["label"])
    n = max(1, len(rows))
    fig, axes = plt.subplots(n, 3, figsize=(13, 2.9 * n + 0.6), squeeze=False)
    for axrow, (unit, sweeps) in zip(axes, rows.items(), strict=False):
        for ax, (key, label) in zip(axrow, _PANELS, strict=True):
            for sw, ok in sweeps:
                pts = [(sw["nominal_strength"], nom[key])]
                pts += [(c["strength"], c["summary"][key]) for c in ok]
                xs, ys, err = _curve(pts)
                ax.errorbar(xs, ys, yerr=err, marker="o", ms=4, capsize=3, label=sw["label"])
            ax.set_xlabel(f"strength ({unit})")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        axrow[0].legend(fontsize=7, loc="best")
    title = f"robustness of {result['algo']}: mean and 95% CI per strength (first point: nominal)"
    if missing:
        title += f"\nno numbers: {', '.join(missing)} (see robustness.md)"
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)


def write_robustness(result: dict[str, Any], out: str | Path) -> dict[str, Path]:
    """Write the three files into folder ``out`` (atomically); their paths."""
    out = Path(out)
    paths = {
        "json": write_json_atomic(out / "robustness.json", _json_safe(result)),
        "md": write_bytes_atomic(out / "robustness.md", robustness_markdown(result).encode()),
        "png": robustness_figure(result, out / "robustness.png"),
    }
    return paths


def _json_safe(obj: Any) -> Any:
    """NaN/inf -> null, so the JSON is standard."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj
