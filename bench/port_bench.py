"""A demo port onto loihi-emu end to end: this tree against commit 2ea6f5e, in the same run.

Both sides run ``qnm-hw port --bundle B --quantum aer-statevector --neuro loihi-emu --episodes 6
--seed 0`` (each in a fresh process, so start-up counts) on the same bundle, alternating over
``--rounds`` rounds so the shared machine's load hits them alike; each side's figure is its
median wall and CPU seconds (user + system of the process, all threads). The load average is
recorded before and after every run.

The bundle: ``--bundle B``, or a demo run (``run --preset demo``) trained and exported by the old
tree, once, in a temporary folder. A bundle the old tree exports is one both trees read (the
bundle format is version 2 in both; this tree's exports add files 2ea6f5e's manifest model
refuses, and its run config has keys 2ea6f5e does not know).

The old side: ``--old PATH`` (a checkout of the old code; its interpreter is ``--old-python``,
else ``PATH/.venv/bin/python``), else a detached worktree of :data:`OLD_COMMIT` under
``.bench-old/`` with its own venv (:func:`bench.speedup_bench.old_tree`), so it resolves its own
entry points.

Results: each run's verdict and action agreement, and the fields of the two reports that
differ (timings aside). Since 2ea6f5e one change on this path changes decisions, by design:
d8982d6, the shield's ``evade`` rule (an evade that may repeat an unsafe move is unsafe; before,
evade was never unsafe: velocity violations behind the shield, the bug it fixed). So the
reports differ. ``--evade-as-old`` runs this tree once more with 2ea6f5e's evade rule put back
in that process only (``unsafe_actions`` with the evade column cleared), and lists the fields
where that report differs from the old one: none, if nothing else changed the maths.

Usage: ``python -m bench.port_bench [--old PATH [--old-python PY]] [--bundle B] [--rounds 2]
[--evade-as-old]``; writes ``bench/results/port_speed.json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from bench.common import save_result
from bench.speedup_bench import ROOT, old_tree, timed_cli

OLD_COMMIT = "2ea6f5e"
PORT = ["--quantum", "aer-statevector", "--neuro", "loihi-emu", "--episodes", "6", "--seed", "0"]
#: Report fields that are timings (or where and when), not results.
NOT_RESULTS = ("date", "bundle", "performance")
#: 2ea6f5e's shield rule for ``evade`` (never unsafe), put back for ``--evade-as-old``.
EVADE_AS_OLD = (
    "from qnm_hw.safety import shield as _s; _new = _s.unsafe_actions\n"
    "def _old(obs, **kw):\n"
    "    out = _new(obs, **kw); out[:, _s.EVADE] = False; return out\n"
    "_s.unsafe_actions = _old\n"
)


def cli(tree: Path, python: Path, args: list[str], prelude: str = "") -> dict[str, Any]:
    """Run ``tree``'s ``qnm-hw ARGS`` with ``python``: :func:`bench.speedup_bench.timed_cli`.

    ``prelude``: Python run in that process before the CLI (``--evade-as-old`` only).
    """
    return timed_cli(tree, args, python=python, prelude=prelude)


def port(tree: Path, python: Path, bundle: Path, out: Path, prelude: str = "") -> dict[str, Any]:
    """One timed port of ``bundle`` by ``tree``; its verdict and agreement (pass 0, fail 3)."""
    run = cli(tree, python, ["port", "--bundle", str(bundle), *PORT, "--out", str(out)], prelude)
    if run["rc"] not in (0, 3):
        raise SystemExit(f"port by {tree} failed (exit {run['rc']}): {run['stderr']}")
    report = json.loads((out / "port_report.json").read_text())
    run.update(verdict=report["verdict"], action_agreement=report["action_agreement"])
    del run["stderr"]
    return run


def differing_fields(a: Any, b: Any, path: str = "") -> list[str]:
    """Paths of the leaves where two reports differ (top-level :data:`NOT_RESULTS` skipped)."""
    if isinstance(a, dict) and isinstance(b, dict):
        keys = sorted(set(a) | set(b))
        out = []
        for k in keys:
            if not path and k in NOT_RESULTS:
                continue
            if k not in a or k not in b:
                out.append(f"{path}.{k}")
            else:
                out += differing_fields(a[k], b[k], f"{path}.{k}")
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [p for i, (x, y) in enumerate(zip(a, b, strict=True))
                for p in differing_fields(x, y, f"{path}[{i}]")]  # fmt: skip
    return [] if a == b else [path or "."]


def _report(folder: Path) -> dict[str, Any]:
    return json.loads((folder / "port_report.json").read_text())


def demo_bundle(tree: Path, python: Path, folder: Path) -> Path:
    """A demo run trained and exported by ``tree`` (the old one: both trees read its bundle)."""
    for args in (
        ["run", "--preset", "demo", "--out", str(folder / "run")],
        ["export", "--run", str(folder / "run"), "--out", str(folder / "bundle")],
    ):
        done = cli(tree, python, args)
        if done["rc"] != 0:
            raise SystemExit(f"{' '.join(args[:3])} by {tree} failed: {done['stderr']}")
    return folder / "bundle"


def rows(runs: dict[str, list[dict[str, Any]]], peer: str) -> list[dict[str, Any]]:
    """The result rows: median wall and CPU seconds, ours against the old tree's."""
    out = []
    for key, unit in (("wall_s", "s"), ("cpu_s", "CPU s")):
        ours = statistics.median(r[key] for r in runs["new"])
        old = statistics.median(r[key] for r in runs["old"])
        out.append({
            "case": "demo port onto aer-statevector + loihi-emu, 6 episodes, "
            + ("wall" if unit == "s" else "CPU time"),
            "ours": ours, "peer": old, "peer_name": peer, "ratio": old / ours,
            "unit": unit, "goal": ">= 2x",
        })  # fmt: skip
    return out


def _arguments(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", type=Path, help="a checkout of the old code (default: 2ea6f5e)")
    ap.add_argument("--old-python", type=Path, help="its interpreter (default PATH/.venv)")
    ap.add_argument("--bundle", type=Path, help="the bundle (default: a demo, old export)")
    ap.add_argument("--rounds", type=int, default=2, help="old/new alternations")
    ap.add_argument("--evade-as-old", action="store_true", help="also ours with the old evade")
    args = ap.parse_args([] if argv is None else argv)  # None: `python -m bench port`'s defaults
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    return args


def main(argv: list[str] | None = None) -> None:
    """Alternate old and new ports, print the medians, the ratio and whether results agree."""
    args = _arguments(argv)
    old = args.old.resolve() if args.old else old_tree(OLD_COMMIT)
    old_py = args.old_python or old / ".venv" / "bin" / "python"
    sides = {"old": (old, old_py), "new": (ROOT, Path(sys.executable))}
    runs: dict[str, list[dict[str, Any]]] = {"old": [], "new": []}
    with tempfile.TemporaryDirectory(prefix="qnm-port-bench-") as tmp:
        bundle = args.bundle.resolve() if args.bundle else demo_bundle(old, old_py, Path(tmp))
        for r in range(args.rounds):
            for side, (tree, py) in sides.items():
                run = port(tree, py, bundle, Path(tmp) / f"{side}-{r}")
                runs[side].append(run)
                print(f"round {r} {side}: wall {run['wall_s']:.1f} s, CPU {run['cpu_s']:.1f} s, "
                      f"load {run['load_before']:.1f}, verdict {run['verdict']}, agreement "
                      f"{run['action_agreement']}", flush=True)  # fmt: skip
        first = {side: _report(Path(tmp) / f"{side}-0") for side in sides}
        differ = differing_fields(first["old"], first["new"])
        as_old = None
        if args.evade_as_old:
            run = port(ROOT, Path(sys.executable), bundle, Path(tmp) / "as-old", EVADE_AS_OLD)
            as_old = {**run, "differing_fields": differing_fields(
                first["old"], _report(Path(tmp) / "as-old"))}  # fmt: skip
    summary(runs, differ, as_old, args, bundle)


def _head(tree: Path) -> str:
    """The short commit a checkout is at (its path where git cannot say)."""
    proc = subprocess.run(
        ["git", "-C", str(tree), "rev-parse", "--short=7", "HEAD"],
        capture_output=True,
        text=True,
        check=False,
    )
    return proc.stdout.strip() if proc.returncode == 0 else str(tree)


def summary(runs: dict, differ: list[str], as_old: dict | None, args: Any, bundle: Path) -> None:
    """Print the figures and write ``bench/results/port_speed.json``."""
    peer = f"commit {OLD_COMMIT}" if not args.old else f"commit {_head(args.old)}"
    table = rows(runs, peer)
    for row in table:
        print(f"{row['case']}: old {row['peer']:.1f}, ours {row['ours']:.1f} {row['unit']}, "
              f"speed-up {row['ratio']:.2f}x")  # fmt: skip
    print(f"report fields that differ (old vs ours): {len(differ)} {differ[:6]}")
    if as_old is not None:
        print(f"ours with 2ea6f5e's evade rule: {as_old['verdict']}, agreement "
              f"{as_old['action_agreement']}, fields that differ from the old report: "
              f"{as_old['differing_fields'] or 'none'}")  # fmt: skip
    command = "python -m bench.port_bench" + "".join(
        f" --{flag.replace('_', '-')} {value}"
        for flag, value in (
            ("old", args.old),
            ("old_python", args.old_python),
            ("bundle", args.bundle),
        )
        if value is not None
    )
    command += f" --rounds {args.rounds}" + (" --evade-as-old" if args.evade_as_old else "")
    save_result(
        "port_speed", table, rounds=args.rounds, runs=runs, port_args=PORT,
        bundle="a demo run trained and exported by the old tree" if not args.bundle
        else str(bundle), differing_fields=differ, evade_as_old=as_old, command=command,
    )  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1:])
