"""Reproduce the paper-scale experiments with one command, resumably.

Usage (from the repository root, after ``make install``)::

    .venv/bin/python -m experiments.reproduce paper --dry-run   # the plan, its runtime, its files
    .venv/bin/python -m experiments.reproduce paper             # run it (rerun to resume)
    .venv/bin/python -m experiments.reproduce fair              # the fair-instrument protocol

A *target* is a list of steps, each one command of the project's own (``qnm-hw compare``, the
``bench`` analysis scripts), with the runtime to expect and the artefacts it writes. Steps run
in order in their own processes; a step that finishes is recorded in
``runs/reproduce/TARGET.json`` (with its command), so a rerun skips it, and a stopped step is
rerun, which resumes it: ``qnm-hw compare`` and ``bench.fair_tuning`` reuse every run that
finished. A step whose command changed since it finished runs again. The first failing step
stops the target with its exit code.

Runtimes are this 2-core machine's (two runs at a time beside other jobs): the paper comparison
took about 7 h (docs/claims.md), the ablations' runs 10-25 min each
(``bench/results/paper-compare/ablations/ablations.md``), a paper-preset run 23 min at the
median; the fair target's runs are counted from the protocol (its seeds, rows and tuned
configurations) at that median.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.fair_analysis import PROTOCOL, load_protocol, protocol_rows
from qnm_hw.core.atomic import write_json_atomic
from qnm_hw.core.parsing import loads_json

ROOT = Path(__file__).resolve().parents[1]
STATE_DIR = Path("runs/reproduce")
#: The paper comparison's rows (docs/claims.md), and the ablations (bench.paper_ablations).
PAPER_ROWS = "mappo,mappo-lag,maddpg,prior,random,hybrid,vdn-snn,qmix,qmix-lag"
ABLATIONS = "fusion,guard,lagrangian,planner,shield,uniform-plans"
#: Median wall minutes of one paper-preset run here, two at a time (docs/claims.md).
RUN_MINUTES = 23.0
JOBS = 2


@dataclass(frozen=True)
class Step:
    """One command of a target.

    Attributes:
        name: Short stable name (the state file records it).
        argv: The command; ``qnm-hw`` and ``python`` are this interpreter's (see :func:`resolve`).
        minutes: Wall minutes to expect here from scratch.
        artefacts: What it writes (paths from the repository root).
        why: One line: what the step is for.
    """

    name: str
    argv: tuple[str, ...]
    minutes: float
    artefacts: tuple[str, ...]
    why: str

    def command(self) -> str:
        """The command as a user would type it."""
        return " ".join(self.argv)


def paper_steps() -> list[Step]:
    """The paper comparison (10 seeds), its claims, the ablations (5 seeds) and their table."""
    compare = ("qnm-hw", "compare", "--preset", "paper")
    jobs = ("--jobs", str(JOBS))
    return [
        Step(
            "paper-compare",
            (
                *compare,
                "--seeds",
                "10",
                "--algos",
                PAPER_ROWS,
                *jobs,
                "--out",
                "runs/paper-compare",
            ),
            7 * 60,
            ("runs/paper-compare/compare.{json,md,png,pdf}", "runs/paper-compare/tables/"),
            "every row at the paper preset, 10 seeds, 200 episodes per run",
        ),
        Step(
            "paper-claims",
            ("python", "-m", "bench.paper_claims", "runs/paper-compare"),
            2,
            ("bench/results/paper-compare/claims.{json,md}",),
            "each of the paper's claims judged from the comparison's runs",
        ),
        Step(
            "paper-ablations-runs",
            (
                *compare,
                "--seeds",
                "5",
                "--algos",
                "hybrid",
                "--ablate",
                ABLATIONS,
                "--out",
                "runs/paper-ablations",
            ),  # fmt: skip
            (5 * RUN_MINUTES + 30 * 15) / JOBS,
            ("runs/paper-ablations/compare.{json,md,png,pdf}",),
            "the hybrid and its six ablations, 5 seeds (own folder: the 10-seed analysis stays)",
        ),
        Step(
            "paper-ablations",
            ("python", "-m", "bench.paper_ablations", "runs/paper-ablations"),
            1,
            ("bench/results/paper-compare/ablations/",),
            "ablated minus full hybrid per seed, Holm over the table",
        ),
    ]


def fair_steps(protocol: dict[str, Any]) -> list[Step]:
    """The fair-instrument protocol: power, tuning, the reported comparison, its analysis.

    The reported comparison runs the protocol's rows less those it marks as waiting for code
    (``[rows] needs``); its families' rows come from :func:`bench.fair_analysis.protocol_rows`.
    """
    seeds, tuning = protocol["seeds"], protocol["tuning"]
    waiting = protocol["rows"].get("needs", {})
    rows = [r for r in protocol_rows(protocol) if r not in waiting]
    configs = sum(len(tuning["configurations"].get(r, [])) for r in tuning["tuned_rows"])
    tuning_runs = configs * len(seeds["validation"])
    reported_runs = len(rows) * seeds["reported_count"]
    out = "runs/fair-reported"
    later = f" ({', '.join(sorted(waiting))} wait for their code)" if waiting else ""
    return [
        Step(
            "fair-power",
            ("python", "-m", "bench.fair_power"),
            1,
            ("bench/results/protocol/power.{json,md}",),
            "the seed count, from the variances already measured",
        ),
        Step(
            "fair-tuning",
            ("python", "-m", "bench.fair_tuning", "--executor", "local", "--jobs", str(JOBS)),
            tuning_runs * RUN_MINUTES / JOBS,
            (
                "runs/fair-tuning/",
                "bench/results/fair/tuning.json",
                "bench/results/fair/chosen.toml",
            ),
            f"{tuning_runs} validation runs: every tuned row's configurations, the choice",
        ),
        Step(
            "fair-reported",
            (
                "qnm-hw",
                "compare",
                "--preset",
                "paper",
                "--config",
                "bench/results/fair/chosen.toml",
                "--first-seed",
                str(seeds["reported_first"]),
                "--seeds",
                str(seeds["reported_count"]),
                "--algos",
                ",".join(rows),
                "--jobs",
                str(JOBS),
                "--out",
                out,
            ),  # fmt: skip
            reported_runs * RUN_MINUTES / JOBS,
            (f"{out}/compare.{{json,md,png,pdf}}", f"{out}/runs/"),
            f"the reported comparison: {len(rows)} rows x {seeds['reported_count']} seeds{later}",
        ),
        Step(
            "fair-untrained",
            ("python", "-m", "bench.fair_untrained", out),
            seeds["reported_count"] * 2,
            (f"{out}/runs/hybrid/seed-*/evaluations/untrained.csv",),
            "the untrained-network control of every hybrid run",
        ),
        Step(
            "fair-analysis",
            ("python", "-m", "bench.fair_analysis", out),
            2,
            ("bench/results/fair/",),
            "every family's verdict by the protocol's rules",
        ),
        Step(
            "fair-reliability",
            ("python", "-m", "bench.reliability_claims", out, "--evaluate"),
            reliability_evaluations(protocol) * EVAL_MINUTES / JOBS,
            (f"{out}/runs/*/seed-*/evaluations/reliability*/", "bench/results/fair/reliability.*"),
            "the reliability families: robustness evaluations of the runs they compare "
            "(hybrid@no-fusion: --ablate fusion), then their verdicts",
        ),
    ]


#: Minutes of one reliability evaluation of a run: nominal and six conditions, 10 episodes each.
EVAL_MINUTES = 6.0


def reliability_evaluations(protocol: dict[str, Any]) -> int:
    """How many robustness evaluations ``bench.reliability_claims --evaluate`` makes."""
    from bench.reliability_claims import needed_rows

    families = [f for f in protocol["family"] if "reliability_claims" in f.get("judged_by", "")]
    return len(needed_rows(families)) * protocol["seeds"]["reported_count"]


TARGETS: dict[str, Callable[[], list[Step]]] = {
    "paper": paper_steps,
    "fair": lambda: fair_steps(load_protocol(PROTOCOL)[0]),
}


def resolve(argv: Sequence[str]) -> list[str]:
    """``qnm-hw`` and ``python`` as this interpreter's (the venv the command runs in)."""
    head = {"python": sys.executable, "qnm-hw": str(Path(sys.executable).with_name("qnm-hw"))}
    return [head.get(argv[0], argv[0]), *argv[1:]]


def read_state(path: Path) -> dict[str, str]:
    """``{step name: its command}`` of the finished steps (none when there is no state yet)."""
    if not path.is_file():
        return {}
    data = loads_json(path.read_text(encoding="utf-8"), f"reproduction state {path}")
    return {str(k): str(v) for k, v in data.get("done", {}).items()}


def plan_lines(target: str, steps: Sequence[Step], done: dict[str, str]) -> list[str]:
    """The plan as printed: each step, its command, runtime, artefacts, and whether it is done."""
    left = sum(s.minutes for s in steps if done.get(s.name) != s.command())
    lines = [
        f"reproduce {target}: {len(steps)} steps, about {_hours(left)} left "
        f"of {_hours(sum(s.minutes for s in steps))} from scratch (2 cores, {JOBS} runs at a time)"
    ]
    for i, step in enumerate(steps, 1):
        status = "done" if done.get(step.name) == step.command() else "to run"
        lines += [
            f"{i}. {step.name} [{status}, about {_hours(step.minutes)}]: {step.why}",
            f"   $ {step.command()}",
            f"   writes {', '.join(step.artefacts)}",
        ]
    return lines


def _hours(minutes: float) -> str:
    return f"{minutes:.0f} min" if minutes < 90 else f"{minutes / 60:.1f} h"


def run_plan(steps: Sequence[Step], state: Path) -> int:
    """Run the steps not done yet, in order, recording each that finishes; 0 or the failing code.

    Each step is a subprocess in the repository root, its output passed through.
    """
    done = read_state(state)
    for step in steps:
        if done.get(step.name) == step.command():
            print(f"{step.name}: done, skipped", flush=True)
            continue
        print(f"{step.name}: $ {step.command()}", flush=True)
        code = subprocess.run(resolve(step.argv), cwd=ROOT, check=False).returncode
        if code != 0:
            print(f"{step.name} failed (exit {code}); rerun the same command to resume", flush=True)
            return code
        done[step.name] = step.command()
        write_json_atomic(state, {"done": done})
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m experiments.reproduce TARGET [--dry-run]``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("target", choices=sorted(TARGETS))
    ap.add_argument("--dry-run", action="store_true", help="print the plan and run nothing")
    ap.add_argument("--state", type=Path, help="state file (default runs/reproduce/TARGET.json)")
    args = ap.parse_args(argv)
    steps = TARGETS[args.target]()
    state = args.state or ROOT / STATE_DIR / f"{args.target}.json"
    print("\n".join(plan_lines(args.target, steps, read_state(state))), flush=True)
    if args.dry_run:
        return 0
    return run_plan(steps, state)


if __name__ == "__main__":
    sys.exit(main())
