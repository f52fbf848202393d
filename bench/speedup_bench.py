"""Paper preset end to end: this tree against commit 3886487, in the same run, same machine.

Figures: wall seconds and CPU seconds (user + system of the run's process, all threads) of
each run. Both sides run ``qnm-hw run`` on the paper preset (10 agents, 40x40x10 forest,
aer-noisy with its mitigation + nengo-cpu) with the same seed and ``--episodes`` training
episodes (default 3), with ``eval_every = 10`` and ``eval_episodes = 1`` pinned as at the old
commit (one evaluation episode after the last training episode, then the final recorded
evaluation and the report), each in a fresh process so start-up counts. The old side is a
detached git worktree of :data:`OLD_COMMIT` (kept under ``.bench-old/``, made on first use),
run from its own folder by its own venv (the old tree installed editable, our third-party
packages through a ``.pth``), so it imports its own ``qnm_hw``, presets and entry points with
the same libraries as ours. The two alternate over ``--rounds``
rounds (the machine is shared: both see the same load) and each side's figure is its median.

Results unchanged: the bench compares two runs' ``metrics.csv`` and ``eval.csv`` column by
column, wall-clock columns (``*_time_s``, ``*_latency_ms``) excepted, and prints which columns
differ. Against :data:`OLD_COMMIT` the learning columns differ by design (the maths changed
since: DQfD demonstrations, the population readout, the planner's REINFORCE). An optimisation
that claims the same maths is checked with ``--same-as COMMIT``: that commit's tree (made like
the old one, under ``.bench-old/COMMIT``) runs once with the same seed and settings, and every
non-wall-clock column must match ours.

The most an update speed-up could give: ``--floor`` also runs our tree, in the same rounds, with
the spiking DQN's learning switched off (no pre-training, ``updates_per_step = 0``) and the
rest unchanged (the rollout: the Nengo decision, the circuits, the env, the shield; the
planner's own training; evaluation, checkpoints, the report). Its ratio against
:data:`OLD_COMMIT` bounds what any faster, fewer or overlapped DQN update could reach, since
every such lever leaves this part to run.

Usage: ``.venv/bin/python -m bench.speedup_bench [--episodes 3] [--rounds 3] [--seed 0]
[--same-as COMMIT] [--floor]``
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import os
import resource
import shutil
import statistics
import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.common import save_result

ROOT = Path(__file__).resolve().parents[1]
OLD_COMMIT = "3886487"


def _cli_code(tree: Path) -> str:
    """Python code that runs ``tree``'s ``qnm-hw`` console script (its pyproject's entry)."""
    import tomllib

    entry = tomllib.loads((tree / "pyproject.toml").read_text())["project"]["scripts"]["qnm-hw"]
    module, func = entry.split(":")
    return f"import sys; from {module} import {func}; sys.argv[0] = 'qnm-hw'; {func}()"


def old_tree(commit: str = OLD_COMMIT) -> Path:
    """A detached worktree of ``commit`` with its own venv (created once, reused).

    The venv sees this interpreter's third-party packages (a ``.pth`` to its site-packages)
    and has the old tree installed editable, so the old code resolves its own entry points
    (backends, algorithms) rather than ours.
    """
    tree = ROOT / ".bench-old" / commit
    if not (tree / "qnm_hw").is_dir():
        tree.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run(["git", "worktree", "prune"], cwd=ROOT, check=True)
        subprocess.run(
            ["git", "worktree", "add", "--detach", "-f", str(tree), commit],
            cwd=ROOT,
            check=True,
            capture_output=True,
        )
    py = _tree_python(tree)
    if not py.exists():
        venv = py.parents[1]
        subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
        purelib = Path(sysconfig.get_paths(vars={"base": str(venv)})["purelib"])
        deps = Path(importlib.util.find_spec("numpy").origin).parents[1]  # third-party packages
        (purelib / "qnm-deps.pth").write_text(f"{deps}\n")
        subprocess.run(
            [sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps"]
            + ["--no-build-isolation", "-e", str(tree)],
            check=True,
        )
    return tree


def _tree_python(tree: Path) -> Path:
    """The interpreter a tree runs with: ours, or an old tree's own venv."""
    return Path(sys.executable) if tree == ROOT else tree / ".venv" / "bin" / "python"


def timed_cli(
    tree: Path, args: list[str], *, python: Path | None = None, prelude: str = ""
) -> dict[str, Any]:
    """Run ``tree``'s ``qnm-hw ARGS`` in a fresh process; wall and CPU seconds, exit code, load.

    The process imports ``tree``'s own code (``PYTHONPATH`` is the tree, whatever this
    process's is), with ``python`` (default: :func:`_tree_python`). CPU time is user + system
    of the process and its children, all threads: the figure that survives a shared machine,
    where wall time mostly measures the other tenants. ``prelude``: Python run in that process
    before the CLI. ``stderr`` is the last 2000 characters.
    """
    load = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), _children_cpu()
    proc = subprocess.run(
        [str(python or _tree_python(tree)), "-c", prelude + _cli_code(tree), *args],
        cwd=tree,
        env={**os.environ, "PYTHONPATH": str(tree)},
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
    )
    wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "rc": proc.returncode,
        "load_before": load,
        "load_after": os.getloadavg()[0],
        "stderr": proc.stderr[-2000:],
    }


# The old preset's evaluation schedule, pinned, so both sides do the same work whatever the
# preset says now (a later preset evaluates 10 episodes per point).
PIN = 'preset = "paper"\n\n[train]\neval_every = 10\neval_episodes = 1\n'
# Added for the --floor side: the spiking DQN makes no update (pre-training or per step).
NO_LEARNING = "updates_per_step = 0\n\n[neuro]\npretrain_updates = 0\n"


def _run(
    tree: Path, out: Path, episodes: int, seed: int, *, learning: bool = True
) -> tuple[float, float]:
    """Wall and CPU seconds of one ``qnm-hw run --preset paper`` of ``tree``'s code
    (:func:`timed_cli`).

    Args:
        tree: The source tree whose code runs.
        out: The run folder (replaced).
        episodes: Training episodes.
        seed: Master seed.
        learning: False: the spiking DQN makes no update (the ``--floor`` side).
    """
    shutil.rmtree(out, ignore_errors=True)
    pin = out.with_suffix(".toml")
    pin.write_text(PIN if learning else PIN + NO_LEARNING)
    args = ["run", "--config", str(pin), "--episodes", str(episodes), "--seed", str(seed)]
    done = timed_cli(tree, [*args, "--out", str(out)])
    if done["rc"] != 0:
        raise SystemExit(f"paper run of {tree} failed: {done['stderr']}")
    return done["wall_s"], done["cpu_s"]


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _wallclock(column: str) -> bool:
    return column.endswith(("_time_s", "_latency_ms"))


def differing_columns(a: Path, b: Path) -> list[str]:
    """Columns of two metrics CSVs whose values differ (wall-clock columns skipped)."""
    with open(a, newline="") as fa, open(b, newline="") as fb:
        ra, rb = list(csv.DictReader(fa)), list(csv.DictReader(fb))
    if len(ra) != len(rb):
        return ["<row count>"]
    cols = sorted(set(ra[0]) | set(rb[0])) if ra else []
    return [
        c
        for c in cols
        if not _wallclock(c) and any(x.get(c) != y.get(c) for x, y in zip(ra, rb, strict=True))
    ]


def _diffs(a: Path, b: Path) -> dict[str, list[str]]:
    """Differing columns of two run folders' ``metrics.csv`` and ``eval.csv``."""
    return {name: differing_columns(a / name, b / name) for name in ("metrics.csv", "eval.csv")}


def _say(label: str, diffs: dict[str, list[str]]) -> None:
    for name, cols in diffs.items():
        verdict = "identical (wall-clock columns aside)" if not cols else "differs in "
        print(f"{label} {name}: {verdict}{', '.join(cols)}")


def _rows(args: argparse.Namespace, walls: dict, cpus: dict) -> list[dict]:
    case = f"paper preset, {args.episodes} episodes (aer-noisy + nengo-cpu)"
    sides = {"new": "", "floor": ", no DQN updates (the floor)"}
    return [
        {
            "case": case + (", wall" if unit == "s" else ", CPU time") + label,
            "ours": statistics.median(fig[side]),
            "peer": statistics.median(fig["old"]),
            "peer_name": f"commit {OLD_COMMIT}",
            "ratio": statistics.median(fig["old"]) / statistics.median(fig[side]),
            "unit": unit,
            "goal": ">= 3x",
        }
        for side, label in sides.items()
        if walls.get(side)
        for fig, unit in ((walls, "s"), (cpus, "CPU s"))
    ]


def main(argv: list[str] | None = None) -> None:
    """Alternate old and new paper runs, print both medians, the ratio and the result checks."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=3, help="training episodes per run")
    ap.add_argument("--rounds", type=int, default=3, help="old/new alternations")
    ap.add_argument("--seed", type=int, default=0, help="master seed of both runs")
    ap.add_argument(
        "--same-as", metavar="COMMIT", help="also check our results equal this commit's"
    )
    ap.add_argument(
        "--floor", action="store_true", help="also time ours with no DQN updates (the bound)"
    )
    args = ap.parse_args(argv)
    old = old_tree()
    sides = [("old", old, True), ("new", ROOT, True)]
    if args.floor:
        sides.append(("floor", ROOT, False))
    walls: dict[str, list[float]] = {side: [] for side, _, _ in sides}
    cpus: dict[str, list[float]] = {side: [] for side, _, _ in sides}
    same: dict[str, list[str]] | None = None
    with tempfile.TemporaryDirectory(prefix="qnm-speedup-") as tmp:
        outs = {side: Path(tmp) / side for side, _, _ in sides}
        for r in range(args.rounds):
            for side, tree, learning in sides:
                wall, cpu = _run(tree, outs[side], args.episodes, args.seed, learning=learning)
                walls[side].append(wall)
                cpus[side].append(cpu)
                print(f"round {r} {side}: wall {wall:.1f} s, CPU {cpu:.1f} s", flush=True)
        diffs = _diffs(outs["old"], outs["new"])
        if args.same_as:
            ref = Path(tmp) / "same-as"
            _run(old_tree(args.same_as), ref, args.episodes, args.seed)
            same = _diffs(ref, outs["new"])
    rows = _rows(args, walls, cpus)
    print(f"paper preset, {args.episodes} episodes, medians of {args.rounds} alternating rounds:")
    for row in rows:
        print(
            f"  {row['case']}: {OLD_COMMIT} {row['peer']:.1f}, ours {row['ours']:.1f} "
            f"{row['unit']}, speed-up {row['ratio']:.2f}x"
        )
    _say(f"vs {OLD_COMMIT}", diffs)
    if same is not None:
        _say(f"vs {args.same_as}", same)
    command = f"python -m bench.speedup_bench --episodes {args.episodes} --rounds {args.rounds}"
    command += (f" --same-as {args.same_as}" if args.same_as else "") + (
        " --floor" if args.floor else ""
    )
    # The default run is bench/results/speedup.json; other lengths are kept beside it.
    save_result(
        "speedup" if args.episodes == 3 else f"speedup_{args.episodes}ep",
        rows,
        rounds=args.rounds,
        walls=walls,
        cpus=cpus,
        differing_columns=diffs,
        same_as=None if same is None else {"commit": args.same_as, "differing_columns": same},
        command=command,
    )


if __name__ == "__main__":
    main(sys.argv[1:])
