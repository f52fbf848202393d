"""Shared helpers for benchmarks: timing with medians, and atomic result files."""

from __future__ import annotations

import datetime
import os
import platform
import statistics
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from qnm_hw.core.atomic import write_bytes_atomic, write_json_atomic

RESULTS = Path(__file__).parent / "results"


def median_time(
    fn: Callable[[], Any],
    repeats: int = 7,
    warmup: int = 1,
    clock: Callable[[], float] = time.perf_counter,
) -> float:
    """Median time of ``fn()`` in seconds on ``clock`` (wall time by default; pass
    ``time.process_time`` for CPU time) over ``repeats`` runs after ``warmup`` runs."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return statistics.median(times)


def interleaved_ms(
    fns: dict[str, Callable[[], Any]], repeats: int, warmup: int = 1
) -> dict[str, dict[str, float]]:
    """Median wall and process CPU ms of each of ``fns``, called in turn in every round (so
    drift in the machine's speed hits them alike) after ``warmup`` calls of each in turn."""
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    times: dict[str, dict[str, list[float]]] = {k: {"wall": [], "cpu": []} for k in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            w, c = time.perf_counter(), time.process_time()
            fn()
            times[name]["wall"].append(1e3 * (time.perf_counter() - w))
            times[name]["cpu"].append(1e3 * (time.process_time() - c))
    return {k: {clock: statistics.median(v) for clock, v in t.items()} for k, t in times.items()}


def machine() -> dict[str, Any]:
    """A short description of the machine the figures come from."""
    return {
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(),
    }


def git(*args: str) -> str:
    """``git ARGS`` in this checkout, stripped; "" where there is no git or no repository."""
    try:
        proc = subprocess.run(
            ["git", "-C", str(RESULTS.parent), *args],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except (OSError, subprocess.TimeoutExpired):
        return ""
    return proc.stdout.strip() if proc.returncode == 0 else ""


_NOT_CODE = (":(top,exclude)bench/results", ":(top,exclude)README.md", ":(top,exclude)docs")


def measured() -> dict[str, Any]:
    """When, at which commit and under what load the figures were taken: a figure is only
    comparable with another taken at the same load (this machine is shared)."""
    # "-dirty" marks uncommitted code: results, README and docs are rewritten by the benches.
    changed = git("status", "--porcelain", "--untracked-files=no", "--", ":/", *_NOT_CODE)
    commit = git("rev-parse", "--short=7", "HEAD")
    return {
        "commit": f"{commit}-dirty" if commit and changed else commit,
        "date": datetime.date.today().isoformat(),
        "load_1min": round(os.getloadavg()[0], 2),
    }


def save_result(name: str, rows: list[dict[str, Any]], **extra: Any) -> Path:
    """Write ``bench/results/<name>.json`` atomically (rows of case, ours, peer, ratio, unit)."""
    data = {"name": name, "machine": machine(), "measured": measured(), "rows": rows, **extra}
    return write_json_atomic(RESULTS / f"{name}.json", data)


def save_report(folder: Path, stem: str, data: Any, text: str) -> None:
    """Write ``folder/<stem>.json`` (``data``, JSON-safe) and ``folder/<stem>.md`` atomically."""
    folder.mkdir(parents=True, exist_ok=True)
    write_json_atomic(folder / f"{stem}.json", data)
    write_bytes_atomic(folder / f"{stem}.md", text.encode("utf-8"))
