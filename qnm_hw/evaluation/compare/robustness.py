"""The comparison's opt-in robustness family (``compare --robustness SPEC``).

Every run of the comparison is evaluated under the SPECs' conditions
(:mod:`qnm_hw.evaluation.robustness`, ``RUN/evaluations/robustness/robustness.json``); this
module reads those files back and reports, per condition, the same statistics as the nominal
family: per row the IQM and mean of the per-run values with 95% stratified bootstrap CIs, and
paired Wilcoxon tests of the reference against every row (runs with equal seed are pairs),
Holm-adjusted over the whole robustness family (every condition x measure x row), apart from
the nominal family, whose p-values stay what they are without it. Beside them, the pooled
paired interval over every run's episodes (episodes resampled within seeds), the interval of
``qnm-hw robustness`` over the comparison's seeds.

A row whose runs cannot take a condition (a quantum perturbation of a dense baseline, an
attack on a policy that declares no scores) has no values there, and the reason is kept.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

import numpy as np

from qnm_hw.core.atomic import read_regular, write_bytes_atomic
from qnm_hw.core.errors import UserError
from qnm_hw.core.parsing import loads_json
from qnm_hw.evaluation.compare.statistics import holm, summarize, wilcoxon_paired
from qnm_hw.evaluation.compare.tasks import MAX_ROBUSTNESS_BYTES, ROBUSTNESS_DIR
from qnm_hw.evaluation.robustness.metrics import MEASURES, summarise

#: The compared measures of every condition: (key, label, higher is better).
FAMILY_MEASURES = tuple((k, label, hi) for k, label, hi in MEASURES) + (
    ("return_drop", "return drop", False),
    ("violation_rate_increase", "violation-rate increase", False),
)


def read_run(run_dir: Path) -> dict[str, Any]:
    """A run's robustness.json (a missing one is a UserError naming the fix)."""
    path = run_dir / ROBUSTNESS_DIR / "robustness.json"
    if not path.is_file():
        raise UserError(f"{path} is missing; rerun the comparison with the same --robustness")
    return loads_json(read_regular(path, MAX_ROBUSTNESS_BYTES, "robustness file"), str(path))


def _conditions(saved: dict[str, Any]) -> list[dict[str, Any]]:
    return [c for sw in saved["sweeps"] for c in sw["conditions"]]


def _run_value(c: dict[str, Any], key: str) -> float:
    if c["status"] != "ok" or c["summary"][key]["mean"] is None:
        return float("nan")
    return float(c["summary"][key]["mean"])


def collect(out: Path, algos: list[str], seeds: range) -> dict[str, Any]:
    """Per row: its runs' files, the condition labels, the per-seed values and statuses."""
    files = {a: [read_run(out / "runs" / a / f"seed-{k}") for k in seeds] for a in algos}
    labels = [c["label"] for c in _conditions(files[algos[0]][0])]
    values: dict[str, dict[str, dict[str, list[float]]]] = {}
    status: dict[str, dict[str, str]] = {}
    for algo, runs in files.items():
        values[algo] = {lab: {k: [] for k, _, _ in FAMILY_MEASURES} for lab in labels}
        for saved in runs:
            for c in _conditions(saved):
                for key, _, _ in FAMILY_MEASURES:
                    values[algo][c["label"]][key].append(_run_value(c, key))
        first = {c["label"]: c for c in _conditions(runs[0])}
        status[algo] = {
            lab: "ok"
            if first[lab]["status"] == "ok"
            else f"{first[lab]['status']}: {first[lab]['reason']}"
            for lab in labels
        }
    return {"files": files, "labels": labels, "values": values, "status": status}


def _pooled(runs: list[dict[str, Any]], label: str) -> dict[str, Any] | None:
    """The paired interval over every run's episodes of one condition (seeds as strata)."""
    conds = [{c["label"]: c for c in _conditions(r)}[label] for r in runs]
    if any(c["status"] != "ok" for c in conds):
        return None
    lengths = {len(c["episodes"]) for c in conds} | {len(r["nominal"]["episodes"]) for r in runs}
    if len(lengths) != 1:
        return None
    return summarise([c["episodes"] for c in conds], [r["nominal"]["episodes"] for r in runs])


def family(
    out: str | Path, algos: list[str], seeds: range, reference: str, *, reps: int, seed: int
) -> dict[str, Any]:
    """The robustness family of a comparison: values, summaries, tests, Holm over them all."""
    data = collect(Path(out), algos, seeds)
    values, labels = data["values"], data["labels"]
    summaries: dict[str, Any] = {}
    tests: dict[str, Any] = {}
    for lab in labels:
        summaries[lab], tests[lab] = {}, {}
        for key, _, _ in FAMILY_MEASURES:
            summaries[lab][key] = {}
            tests[lab][key] = {}
            for algo in algos:
                s = summarize(np.array(values[algo][lab][key]), reps=reps, seed=seed)
                summaries[lab][key][algo] = None if s is None else s.to_dict()
                if algo == reference:
                    continue
                x, y = np.array(values[reference][lab][key]), np.array(values[algo][lab][key])
                ok = np.isfinite(x).any() and np.isfinite(y).any()
                tests[lab][key][algo] = wilcoxon_paired(x, y).to_dict() if ok else None
    present = [
        (lab, k, a) for lab in labels for k in tests[lab] for a, t in tests[lab][k].items() if t
    ]
    for (lab, k, a), p in zip(
        present, holm([tests[lab][k][a]["p_value"] for lab, k, a in present]), strict=True
    ):
        tests[lab][k][a]["p_holm"] = p
    pooled = {a: {lab: _pooled(data["files"][a], lab) for lab in labels} for a in algos}
    return {
        "specs": data["files"][algos[0]][0]["specs"],
        "conditions": labels,
        "measures": [
            {"key": k, "label": lab, "higher_is_better": hi} for k, lab, hi in FAMILY_MEASURES
        ],
        "values": values,
        "status": data["status"],
        "summaries": summaries,
        "pooled": pooled,
        "tests": tests,
        "correction": {
            "method": "Holm-Bonferroni",
            "family": "every robustness test reported (all conditions x measures x rows), "
            "apart from the nominal family",
            "tests": len(present),
        },
    }


def write_family(
    out: str | Path, algos: list[str], seeds: range, reference: str, *, reps: int, seed: int
) -> dict[str, Any]:
    """:func:`family`, with ``tables/robustness.csv`` written."""
    fam = family(out, algos, seeds, reference, reps=reps, seed=seed)
    write_bytes_atomic(Path(out) / "tables" / "robustness.csv", table_csv(fam))
    return fam


def _fmt(v: float | None) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.3g}"


def _cell(s: dict[str, Any] | None, t: dict[str, Any] | None) -> str:
    if s is None:
        return "n/a"
    text = f"{_fmt(s['iqm'])} [{_fmt(s['iqm_ci'][0])}, {_fmt(s['iqm_ci'][1])}]"
    return text + (f" (p_holm {t['p_holm']:.3g})" if t else "")


def markdown(fam: dict[str, Any], reference: str) -> list[str]:
    """compare.md's robustness section: one table per condition, rows x measures."""
    measures = fam["measures"]
    lines = [
        "## Robustness",
        "",
        f"Every run evaluated under {len(fam['conditions'])} conditions (--robustness "
        f"{' '.join(fam['specs'])}; qnm-hw robustness on its final checkpoint, the protocol's "
        "episode count per condition, the same episode seeds as nominal). Cells: IQM over "
        "runs of the per-run mean [95% stratified bootstrap CI], with the paired Wilcoxon "
        f"test of {reference} against the row, Holm-adjusted over the robustness family of "
        f"{fam['correction']['tests']} tests (apart from the nominal family). Drops are "
        "nominal minus perturbed (return) and perturbed minus nominal (violation rate): "
        "positive is worse.",
        "",
    ]
    for lab in fam["conditions"]:
        lines += [
            f"### {lab}",
            "",
            "| algorithm | " + " | ".join(m["label"] for m in measures) + " |",
        ]
        lines.append("| --- " * (len(measures) + 1) + "|")
        for algo, per in fam["status"].items():
            if per[lab] != "ok":
                lines.append(f"| {algo} | {per[lab]} |" + " |" * (len(measures) - 1))
                continue
            cells = [
                _cell(fam["summaries"][lab][m["key"]][algo], fam["tests"][lab][m["key"]].get(algo))
                for m in measures
            ]
            lines.append(f"| {algo} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def table_csv(fam: dict[str, Any]) -> bytes:
    """``tables/robustness.csv``: one row per condition, measure and algorithm."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(
        [
            "condition",
            "measure",
            "algo",
            "n",
            "iqm",
            "iqm_ci_low",
            "iqm_ci_high",
            "mean",
            "p_value",
            "p_holm",
            "status",
        ]
    )
    for lab in fam["conditions"]:
        for key, per in fam["summaries"][lab].items():
            for algo, s in per.items():
                t = fam["tests"][lab][key].get(algo)
                row = [lab, key, algo]
                row += (
                    [
                        s["n"],
                        repr(s["iqm"]),
                        repr(s["iqm_ci"][0]),
                        repr(s["iqm_ci"][1]),
                        repr(s["mean"]),
                    ]
                    if s
                    else [0, "", "", "", ""]
                )
                row += [repr(t["p_value"]), repr(t["p_holm"])] if t else ["", ""]
                w.writerow([*row, fam["status"][algo][lab]])
    return buf.getvalue().encode("utf-8")
