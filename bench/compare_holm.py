"""Re-adjust a committed comparison's raw p-values by Holm over its whole family of tests.

Comparisons written before the family-wide correction adjusted p within each metric only.
This reads ``compare.json`` (default: the committed demo comparison), applies Holm-Bonferroni to
every paired test it reports (all metrics times all rows), prints the tests whose raw p is below
0.05 with their family-adjusted p, and writes ``holm-family.json`` next to it. The raw p-values
are the file's own; nothing is rerun.

Usage: ``.venv/bin/python -m bench.compare_holm [bench/results/compare/compare.json]``
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from bench.common import RESULTS
from qnm_hw.core.atomic import write_json_atomic
from qnm_hw.evaluation.compare.statistics import holm


def family_adjusted(result: dict) -> list[dict]:
    """One row per reported test: metric, row, raw p, Holm p over the whole family."""
    items = [
        (key, algo, t["p_value"])
        for key, per in result["tests"].items()
        for algo, t in per.items()
        if t is not None
    ]
    adjusted = holm([p for _, _, p in items])
    return [
        {"metric": k, "vs": a, "p": p, "p_holm_family": q}
        for (k, a, p), q in zip(items, adjusted, strict=True)
    ]


def main(argv: list[str]) -> None:
    """Print and save the family-wide adjustment of one ``compare.json``."""
    path = Path(argv[0]) if argv else RESULTS / "compare" / "compare.json"
    result = json.loads(path.read_text(encoding="utf-8"))
    rows = family_adjusted(result)
    print(f"{len(rows)} tests, reference {result['reference']}, {result['seeds']} seeds")
    for r in sorted(rows, key=lambda r: r["p"]):
        if r["p"] < 0.05:
            holm_p = r["p_holm_family"]
            print(f"{r['metric']:24s} vs {r['vs']:8s} p = {r['p']:.4f}  Holm = {holm_p:.4f}")
    out = {
        "source": path.name,
        "reference": result["reference"],
        "seeds": result["seeds"],
        "correction": "Holm-Bonferroni over every reported test",
        "tests": rows,
        "smallest_adjusted_p": min(r["p_holm_family"] for r in rows),
        "command": "python -m bench.compare_holm",
    }
    write_json_atomic(path.with_name("holm-family.json"), out)


if __name__ == "__main__":
    main(sys.argv[1:])
