"""The hybrid's ablations at the paper preset (issue 15): ablated minus full hybrid, per seed.

Reads a comparison folder that ``qnm-hw compare --preset paper --seeds 5 --algos hybrid
--ablate NAMES --out DIR`` analysed (``DIR/compare.json``: every row's per-seed values of the
final policy's evaluation protocol, 10 greedy episodes per run on seeds disjoint from
training). Runs with the same seed are paired (same master seed, same evaluation episodes).

The comparison's own tests are Wilcoxon signed-rank, which cannot go below p = 0.0625 with 5
pairs. This table is the issue-12 ablation table's (:func:`bench.hybrid_experiment.ablation_row`):
the per-seed difference, its 95% t-interval over seeds and the paired t-test's p, Holm-adjusted
over the whole table (every ablation x return, violation rate, coverage). That rule is the one
fixed at 30 episodes before these runs; nothing here was chosen after they were read.

Writes ``bench/results/paper-compare/ablations/`` (``ablations.{json,md}`` and the comparison's
own ``compare.{json,md,png}``), with each row's wall minutes per run from the results log of the
folder the runs were made in (``--runs``; default ``DIR``). Usage:
``.venv/bin/python -m bench.paper_ablations DIR [--runs RUNS_DIR]``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from bench.common import RESULTS, save_report
from bench.hybrid_experiment import (
    ABLATION_METRICS,
    ablation_lines,
    ablation_row,
    finite,
    holm_over_family,
)
from bench.paper_claims import minutes_lines, run_minutes
from qnm_hw.core.atomic import write_bytes_atomic
from qnm_hw.evaluation.compare.runner import RESULTS_FILE

OUT = RESULTS / "paper-compare" / "ablations"
KEYS = (*ABLATION_METRICS, "return_unseen", "snd")  # the last two reported, not tested
COPIED = ("compare.json", "compare.md", "compare.png")
#: Copied where the comparison has it (its PDF figure: comparisons drawn since issue 36).
COPIED_IF_THERE = ("compare.pdf",)


def ablations(compare: dict[str, Any]) -> dict[str, Any]:
    """Every ``hybrid~NAME`` row of an analysed comparison against the full hybrid."""
    values = compare["values"]
    if "hybrid" not in values:
        raise SystemExit("the comparison has no hybrid row; run it with --algos hybrid")
    base = values["hybrid"]
    out: dict[str, Any] = {}
    for row, vals in values.items():
        if not row.startswith("hybrid~"):
            continue
        per_seed = {
            str(k): {m: vals[m][k] - base[m][k] for m in KEYS} for k in range(compare["seeds"])
        }
        out[row.removeprefix("hybrid~")] = ablation_row(per_seed, KEYS)
    if not out:
        raise SystemExit("the comparison has no ablation row; run it with --ablate NAMES")
    holm_over_family(out)
    return {"seeds": compare["seeds"], "ablate": out}


def markdown(res: dict[str, Any]) -> str:
    """The ablation table, with what was measured and how."""
    lines = [
        "# The hybrid's ablations at the paper preset",
        "",
        f"Paper preset, {res['seeds']} seeds per row; values from the final policy's evaluation "
        "protocol on the training world (`compare.md` beside this file holds every metric and "
        "the unseen worlds). Rule: `bench/paper_ablations.py`.",
        "",
    ]
    minutes = minutes_lines(res.get("run_minutes", {}))
    return "\n".join(lines + ablation_lines(res["ablate"]) + [""] + minutes) + "\n"


def main(argv: list[str] | None = None) -> None:
    """Write the ablation table and copy the comparison's own artefacts beside it."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", nargs="?", default="runs/paper-compare", type=Path)
    ap.add_argument("--runs", type=Path, help="the folder whose results log has the runs")
    args = ap.parse_args(argv)
    folder = args.folder
    res = ablations(json.loads((folder / "compare.json").read_text()))
    log = args.runs or folder
    if args.runs is not None and not (log / RESULTS_FILE).is_file():
        raise SystemExit(f"{log / RESULTS_FILE} does not exist; --runs takes a compare --out DIR")
    if (log / RESULTS_FILE).is_file():
        rows = [f"hybrid~{name}" for name in res["ablate"]]
        res["run_minutes"] = run_minutes(log, rows)
    text = markdown(res)
    save_report(OUT, "ablations", finite(res), text)
    for name in COPIED + tuple(n for n in COPIED_IF_THERE if (folder / n).is_file()):
        write_bytes_atomic(OUT / name, (folder / name).read_bytes())
    print(text)


if __name__ == "__main__":
    main()
