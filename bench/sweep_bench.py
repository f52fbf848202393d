"""The paper comparison as a sweep: this tree against commit 2ea6f5e, in the same run (issue 38).

What users wait for is the sweep (the paper's 9 algorithms x 10 seeds x 200 episodes), so this
times whole ``qnm-hw compare`` calls of both trees on the paper preset, alternating old and new
over ``--rounds`` (the machine is shared: both see the same load; each side's figure is its
median). Each call trains ``--seeds`` seeds of every algorithm for a few episodes with the
evaluation schedule pinned (one evaluation episode every 10 episodes and one per world set at
the end, as :data:`bench.speedup_bench.PIN`), in a fresh folder, so start-up, set-up, the final
evaluation and the comparison's analysis all count. Figures: wall seconds and CPU seconds
(user + system of the whole process tree: ``RUSAGE_CHILDREN``).

The hybrid's demonstrations are cut to one episode and 100 pre-training updates on both
sides (:func:`_pin`), so that its episodes past the first learn, as 190 of the paper's 200 do;
the model's fixed part then holds one demonstration episode and 100 pre-training updates where
the paper has 10 and 1,000 (about 15 s of CPU more per hybrid run, not modelled).

Each side runs at two training lengths, ``--episodes`` E1 and E2, so its cost splits into a
per-episode part and a fixed part (set-up, final evaluation, analysis): per episode =
(C(E2) - C(E1)) / (E2 - E1), fixed = C(E1) - E1 x per episode. The modelled full-size sweep is
``10 / seeds x (fixed + 200 x per episode)`` at the pinned evaluation schedule (the protocol's
10-episode evaluations every 10 episodes add to both sides alike and are not modelled).

The new side may add flags only it has (``--new-flags "--seed-batch 10"``); the old one runs
as it did. The old side is a detached worktree of :data:`OLD_COMMIT` with its own venv
(:func:`bench.speedup_bench.old_tree`), so it imports its own ``qnm_hw`` and entry points.

Usage: ``.venv/bin/python -m bench.sweep_bench [--seeds 2] [--episodes 1,3] [--rounds 1]
[--algos ...] [--jobs 2] [--new-flags "..."] [--preset paper]``
"""

from __future__ import annotations

import argparse
import csv
import shlex
import shutil
import statistics
import sys
import tempfile
from pathlib import Path

from bench.common import save_result
from bench.speedup_bench import ROOT, old_tree, timed_cli

OLD_COMMIT = "2ea6f5e"
#: The paper comparison's rows (README "Reproducing the paper"), all of which 2ea6f5e has.
PAPER_ALGOS = "mappo,mappo-lag,maddpg,prior,random,hybrid,vdn-snn,qmix,qmix-lag"
FULL_EPISODES, FULL_SEEDS = 200, 10


def _pin(preset: str) -> str:
    """The sweep's run config: the evaluation schedule pinned, and the hybrid's demonstrations
    cut to one episode and 100 pre-training updates, so that its training episodes past the
    first are learning episodes (at the paper's 10, a short sweep would time demonstrations
    only, where the prior acts and nothing is updated)."""
    train = "[train]\neval_every = 10\neval_episodes = 1\n"
    demos = "[neuro]\ndemo_episodes = 1\npretrain_updates = 100\n"
    return f'preset = "{preset}"\n\n{train}\n{demos}'


def sweep(
    tree: Path, out: Path, *, preset: str, algos: str, seeds: int, episodes: int, jobs: int,
    flags: tuple[str, ...] = (),
) -> tuple[float, float, dict[str, float]]:  # fmt: skip
    """Wall and CPU seconds of one ``qnm-hw compare`` of ``tree``'s code into a fresh ``out``,
    and its rows' :func:`episode_seconds`."""
    shutil.rmtree(out, ignore_errors=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    pin = out.with_suffix(".toml")
    pin.write_text(_pin(preset))
    args = ["compare", "--config", str(pin), "--algos", algos, "--seeds", str(seeds)]
    args += ["--episodes", str(episodes), "--eval-episodes", "1", "--jobs", str(jobs)]
    done = timed_cli(tree, [*args, *flags, "--out", str(out)])
    if done["rc"] != 0:
        raise SystemExit(f"compare of {tree} failed: {done['stderr']}")
    return done["wall_s"], done["cpu_s"], episode_seconds(out)


def episode_seconds(out: Path) -> dict[str, float]:
    """Per row of a finished sweep in ``out``: the mean wall seconds of a training episode
    (``metrics.csv``'s ``episode_time_s`` over every seed's episodes). Where the sweep's
    extra cost per episode lies, row by row (wall time of the same shared machine)."""
    rows: dict[str, list[float]] = {}
    for metrics in sorted(out.glob("runs/*/seed-*/metrics.csv")):
        with open(metrics, newline="") as fh:
            times = [float(r["episode_time_s"]) for r in csv.DictReader(fh)]
        rows.setdefault(metrics.parents[1].name, []).extend(times)
    return {row: statistics.fmean(t) for row, t in rows.items() if t}


def full_size(costs: dict[int, float], seeds: int) -> float:
    """The modelled full sweep (``FULL_SEEDS`` seeds x ``FULL_EPISODES`` episodes) from two
    training lengths' costs ``{episodes: seconds}`` of a ``seeds``-seed sweep."""
    (e1, c1), (e2, c2) = sorted(costs.items())
    per_episode = (c2 - c1) / (e2 - e1)
    fixed = c1 - e1 * per_episode
    return FULL_SEEDS / seeds * (fixed + FULL_EPISODES * per_episode)


def _rows(figs: dict, args: argparse.Namespace, lengths: list[int]) -> list[dict]:
    rows = []
    for unit, k in (("s", 0), ("CPU s", 1)):
        for e in lengths:
            old = statistics.median(x[k] for x in figs["old"][e])
            new = statistics.median(x[k] for x in figs["new"][e])
            case = f"{args.preset} sweep, {args.seeds} seeds x {e} episodes, {unit}"
            rows.append({"case": case, "ours": new, "peer": old, "ratio": old / new, "unit": unit})
        model = {
            side: full_size({e: statistics.median(x[k] for x in figs[side][e]) for e in lengths},
                            args.seeds)
            for side in ("old", "new")
        }  # fmt: skip
        rows.append({
            "case": f"modelled full sweep ({FULL_SEEDS} seeds x {FULL_EPISODES} episodes), {unit}",
            "ours": model["new"], "peer": model["old"], "ratio": model["old"] / model["new"],
            "unit": unit,
        })  # fmt: skip
    for r in rows:
        r.update(peer_name=f"commit {OLD_COMMIT}", goal=">= 2.5x (CPU, the paper comparison)")
    return rows


def _per_row(figs: dict, episodes: int) -> list[dict]:
    """Each row's training-episode wall seconds in the ``episodes``-long sweeps, old and new."""
    med = {
        side: {
            k: statistics.median(f[2][k] for f in figs[side][episodes])
            for k in figs[side][episodes][0][2]
        }
        for side in ("old", "new")
    }
    out = []
    for row in sorted(set(med["old"]) & set(med["new"])):
        old, new = med["old"][row], med["new"][row]
        out.append(
            {
                "case": f"{row}: a training episode ({episodes}-episode sweep), wall",
                "ours": new,
                "peer": old,
                "ratio": old / new,
                "unit": "s",
                "peer_name": f"commit {OLD_COMMIT}",
            }
        )
    return out


def main(argv: list[str] | None = None) -> None:
    """Alternate old and new sweeps, print each median, the ratios and the full-size model."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--episodes", default="1,3", help="two training lengths, E1,E2")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--algos", default=PAPER_ALGOS)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--new-flags", default="", help="compare flags only this tree has")
    ap.add_argument("--no-save", action="store_true", help="print only (a smoke run)")
    args = ap.parse_args(argv)
    lengths = sorted({int(e) for e in args.episodes.split(",")})
    if len(lengths) != 2 or lengths[0] < 1:
        raise SystemExit("--episodes takes two different positive lengths, e.g. 1,3")
    trees = {"old": old_tree(OLD_COMMIT), "new": ROOT}
    flags = {"old": (), "new": tuple(shlex.split(args.new_flags))}
    figs: dict = {side: {e: [] for e in lengths} for side in trees}
    with tempfile.TemporaryDirectory(prefix="sweep-bench-") as tmp:
        for r in range(args.rounds):
            for e in lengths:
                for side in ("old", "new") if r % 2 == 0 else ("new", "old"):
                    fig = sweep(
                        trees[side], Path(tmp) / f"{side}-{e}-{r}", preset=args.preset,
                        algos=args.algos, seeds=args.seeds, episodes=e, jobs=args.jobs,
                        flags=flags[side],
                    )  # fmt: skip
                    figs[side][e].append(fig)
                    print(f"round {r + 1} {side} {e} ep: wall {fig[0]:.1f} s, CPU {fig[1]:.1f} s")
    rows = _rows(figs, args, lengths)
    rows += _per_row(figs, lengths[-1])
    for row in rows:
        print(f"{row['case']}: new {row['ours']:.1f}, {row['peer_name']} {row['peer']:.1f}, "
              f"ratio {row['ratio']:.2f}x")  # fmt: skip
    if not args.no_save:
        given = sys.argv[1:] if argv is None else argv
        cmd = "python -m bench.sweep_bench " + " ".join(given)
        save_result("sweep", rows, command=cmd.strip(), algos=args.algos, new_flags=args.new_flags)


if __name__ == "__main__":
    main()
