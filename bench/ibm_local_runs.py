"""Demo-sized runs on ``ibm-local`` and ``aer-noisy`` in one go: wall time, failovers, retries.

Through the real console script, each command in a fresh process, the two profiles in turn:

1. ``qnm-hw train --preset demo --quantum P --episodes E --out D/train-P`` for each profile
   (the training episodes and the final evaluation episode);
2. ``qnm-hw evaluate --run D/train-aer-noisy --quantum P --episodes E`` for each profile (the
   same trained policy, evaluated on each backend).

For each command: wall seconds, CPU seconds of its process (user + system, all threads), and
the sums over the episodes it wrote (``metrics.csv`` and ``eval.csv`` for a training run, the
evaluation's ``evaluations/P+nengo-cpu.csv``) of the quantum failures, retries and failovers,
the failovers of every kind, and the circuit executions. A retry is a timed-out or failed call;
a quantum failure is a call that failed over to the prior after its retries; a quantum
failover also counts the agents whose plan distribution was flat (the planner's test, not a
backend fault).

Usage: ``.venv/bin/python -m bench.ibm_local_runs [--episodes 2] [--dir DIR]``; writes
``bench/results/ibm_local_runs.json``. Minutes on 2 cores: not part of ``python -m bench``.
"""

from __future__ import annotations

import argparse
import csv
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.common import RESULTS, machine, measured
from qnm_hw.core.atomic import write_json_atomic

QNM_HW = str(Path(sys.executable).with_name("qnm-hw"))
PROFILES = ("aer-noisy", "ibm-local")
COUNTERS = (
    "quantum_failures",
    "quantum_retries",
    "quantum_failovers",
    "failovers",
    "circuit_executions",
)


def timed(args: list[str]) -> dict[str, float]:
    """Wall and CPU seconds of one ``qnm-hw`` command (it must succeed)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.run(
        [QNM_HW, *args], capture_output=True, text=True, stdin=subprocess.DEVNULL, check=False
    )
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"qnm-hw {' '.join(args)} failed: {proc.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": wall, "cpu_s": cpu}


def sums(files: list[Path]) -> dict[str, float]:
    """The counters summed over every episode row of ``files``; ``episodes``: the rows."""
    rows: list[dict[str, str]] = []
    for path in files:
        with open(path, newline="") as fh:
            rows += list(csv.DictReader(fh))
    out = {key: sum(float(r[key]) for r in rows) for key in COUNTERS}
    return {"episodes": float(len(rows)), **out}


def measure(folder: Path, episodes: int) -> list[dict[str, Any]]:
    """Both commands on both profiles (module docstring), in the order they ran."""
    out = []
    for prof in PROFILES:
        run = folder / f"train-{prof}"
        shutil.rmtree(run, ignore_errors=True)
        args = ["train", "--preset", "demo", "--quantum", prof, "--episodes", str(episodes)]
        got = timed([*args, "--out", str(run)])
        counts = sums([run / "metrics.csv", run / "eval.csv"])
        out.append({"command": " ".join(["qnm-hw", *args]), "quantum": prof, **got, **counts})
    trained = folder / f"train-{PROFILES[0]}"
    for prof in PROFILES:
        args = ["evaluate", "--run", str(trained), "--quantum", prof, "--episodes", str(episodes)]
        got = timed(args)
        counts = sums([trained / "evaluations" / f"{prof}+nengo-cpu.csv"])
        shown = " ".join(["qnm-hw", *args]).replace(str(trained), "RUN")
        out.append({"command": shown, "quantum": prof, **got, **counts})
    return out


def main(argv: list[str] | None = None) -> None:
    """Run, print and save ``bench/results/ibm_local_runs.json``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=2, help="training / evaluation episodes")
    ap.add_argument("--dir", type=Path, default=None, help="where the runs go (default: temp)")
    args = ap.parse_args([] if argv is None else argv)
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    folder = args.dir or Path(tempfile.mkdtemp(prefix="qnm-hw-ibm-local-"))
    folder.mkdir(parents=True, exist_ok=True)
    results = measure(folder, args.episodes)
    for r in results:
        print(
            f"{r['command']}: {r['wall_s']:.1f} s wall, {r['cpu_s']:.1f} s CPU; "
            + ", ".join(f"{k} {r[k]:g}" for k in ("episodes", *COUNTERS))
        )
    write_json_atomic(
        RESULTS / "ibm_local_runs.json",
        {
            "name": "ibm_local_runs",
            "machine": machine(),
            "measured": measured(),
            "command": f"python -m bench.ibm_local_runs --episodes {args.episodes}",
            "runs": results,
        },
    )


if __name__ == "__main__":
    main(sys.argv[1:])
