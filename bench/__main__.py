"""Run every benchmark, then write ``bench/results/summary.md`` and docs/performance.md's table.

Usage: ``python -m bench [NAME ...]`` (names like ``env``, ``quantum``, ``neuro``);
``python -m bench --summary`` only regenerates the summary and the docs table from the
results already in ``bench/results/``.
"""

from __future__ import annotations

import importlib
import json
import re
import sys
from pathlib import Path

from bench.common import RESULTS, git, machine
from qnm_hw.core.atomic import write_bytes_atomic

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- bench:begin -->", "<!-- bench:end -->"


def _fmt(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.3g}" if abs(value) < 1000 else f"{value:,.0f}"
    return str(value)


def _normalise(row: dict) -> dict:
    """Rows come in two shapes (ours/peer/ratio/unit, or ours_ms/peer_ms/peer): one table."""
    if "ours_ms" in row:
        return {
            "case": row.get("case", ""),
            "ours": row["ours_ms"],
            "peer": row.get("peer_ms", ""),
            "peer_name": row.get("peer", ""),
            "ratio": row.get("ratio_peer_over_ours", ""),
            "unit": "ms",
            "goal": row.get("goal", ""),
        }
    return {"peer_name": "", "goal": "", **row}


def summary_table() -> str:
    """A markdown table of every results file's rows."""
    lines = [
        "| benchmark | case | ours | peer | ratio | unit | goal |",
        "|---|---|---|---|---|---|---|",
    ]
    for path in sorted(RESULTS.glob("*.json")):
        data = json.loads(path.read_text())
        for raw in data.get("rows", []):
            row = _normalise(raw)
            peer = _fmt(row.get("peer", ""))
            if row.get("peer_name"):
                peer = f"{peer} ({row['peer_name']})"
            lines.append(
                f"| {data['name']} | {row.get('case', '')} | {_fmt(row.get('ours', ''))} | "
                f"{peer} | {_fmt(row.get('ratio', ''))} | {row.get('unit', '')} | "
                f"{row.get('goal', '')} |"
            )
    m = machine()
    lines += [
        "",
        "Measured: " + "; ".join(_measured(p) for p in sorted(RESULTS.glob("*.json"))) + ".",
    ]
    lines.append("")
    lines.append(
        f"Machine: {m['cpu_count']} cores, {m['processor']}, {m['platform']}, "
        f"Python {m['python']}. Ratios: peer time / our time, or our rate / peer rate "
        "(above 1: we are faster). "
        "Regenerate with `make bench`."
    )
    return "\n".join(lines) + "\n"


def _measured(path: Path) -> str:
    """``name`` with its commit, date and load; for a file saved before they were recorded, the
    commit that last changed it."""
    data = json.loads(path.read_text())
    at = data.get("measured")
    if at:
        return f"{data['name']} at {at['commit']} on {at['date']}, load {at['load_1min']:g}"
    committed = git("log", "-1", "--format=%h on %ad", "--date=short", "--", str(path))
    return f"{data['name']} committed in {committed or 'an unknown commit'}"


def update_readme(table: str) -> None:
    """Replace the performance table of docs/performance.md (between the bench markers)."""
    readme = ROOT / "docs" / "performance.md"
    text = readme.read_text(encoding="utf-8")
    if BEGIN not in text or END not in text:
        return
    new = re.sub(
        re.escape(BEGIN) + ".*?" + re.escape(END), f"{BEGIN}\n{table}{END}", text, flags=re.S
    )
    write_bytes_atomic(readme, new.encode("utf-8"))


def main(names: list[str]) -> None:
    """Run the named benchmarks (all when none are named) and refresh the summaries."""
    found = sorted(p.stem[: -len("_bench")] for p in Path(__file__).parent.glob("*_bench.py"))
    summary_only = "--summary" in names
    names = [n for n in names if n != "--summary"]
    sys.argv[1:] = []  # each benchmark parses its own options: it runs on its defaults here
    for name in [] if summary_only else names or found:
        if name not in found:
            raise SystemExit(f"unknown benchmark {name!r}; known: {', '.join(found)}")
        print(f"== {name} ==", flush=True)
        importlib.import_module(f"bench.{name}_bench").main()
    table = summary_table()
    write_bytes_atomic(RESULTS / "summary.md", table.encode("utf-8"))
    update_readme(table)
    print(table)


if __name__ == "__main__":
    main(sys.argv[1:])
