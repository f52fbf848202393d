"""Learning curves of two rows of a comparison: early convergence speed and long-term stability.

For the paper's claim "DQNs converge faster in early training but SNNs achieve more stable
long-term policies" (issue 34, item 4: VDN+SNN against its dense twin VDN+DQN), read from a
folder that ``qnm-hw compare --algos vdn-snn,vdn-dqn --out DIR`` made. Per row and seed, from
the run's periodic greedy evaluations (``eval.csv``: every ``[train] eval_every`` training
episodes, ``eval_episodes`` episodes each on the run's fixed evaluation seeds, so one point of
the curve is the mean greedy return of the same episodes after ``after_episode`` training
episodes):

* **final return**: the mean of the curve's points in the last ``--last`` training episodes
  (those with ``after_episode > E - last``, E the run's training episodes);
* **convergence episode** (early convergence speed): the first ``after_episode`` whose point
  reaches ``--fraction`` of the final return (``>= fraction * final``); its resolution is
  ``eval_every``. Undefined (NaN, reported) where the final return is not positive, where
  "a fraction of it" is no target;
* **stability variance** (long-term stability): the sample variance (ddof 1) of the curve's
  points in the same last ``--last`` episodes: how much the greedy policy's return on the same
  episodes moves late in training. At least two points are needed (``--last`` at least twice
  ``eval_every``).

Greedy evaluations, not the training return: the training return mixes the policy with its
epsilon-greedy exploration, whose rate differs along the run (and between rows that explore
differently); a greedy evaluation on fixed episodes measures the policy alone. A compare run
always records them.

For each quantity: the mean over seeds with its 95% t-interval, and the paired difference of
the first row minus the second (paired by seed, over the seeds where both are defined) with
its 95% t-interval and the exact two-sided Wilcoxon signed-rank p (zeros dropped): the
statistics of :mod:`bench.fair_analysis`. Writes ``learning_curves.{json,md}`` to ``--out``.

Usage: ``python -m bench.learning_curves DIR --rows vdn-snn,vdn-dqn [--fraction 0.9]
[--last 20] [--out OUT]``.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import RESULTS, save_report
from bench.fair_analysis import paired, t_interval, wilcoxon_exact
from bench.hybrid_experiment import finite
from qnm_hw.core.errors import UserError
from qnm_hw.evaluation.compare.runner import as_float, read_rows

OUT = RESULTS / "learning-curves"
QUANTITIES = ("convergence_episode", "stability_variance")


def curve(run_dir: Path) -> tuple[np.ndarray, np.ndarray, int]:
    """``(after_episode, mean greedy return, training episodes)`` of one run's ``eval.csv``.

    Raises:
        UserError: a file is missing, or the run has not finished (its last evaluation is not
            after its last training episode).
    """
    evals = read_rows(run_dir / "eval.csv")
    episodes = len(read_rows(run_dir / "metrics.csv"))
    after = np.array([int(as_float(r["after_episode"])) for r in evals])
    returns = np.array([as_float(r["return"]) for r in evals])
    points = np.unique(after)
    if not len(points) or points[-1] != episodes or not np.isfinite(returns).all():
        raise UserError(
            f"{run_dir} has not finished ({episodes} training episodes, last greedy evaluation "
            f"after {points[-1] if len(points) else 'none'}); rerun the comparison to finish it"
        )
    means = np.array([returns[after == p].mean() for p in points])
    return points, means, episodes


def seed_values(run_dir: Path, fraction: float, last: int) -> dict[str, Any]:
    """One run's final return, convergence episode and stability variance (module docstring)."""
    points, means, episodes = curve(run_dir)
    late = points > episodes - last
    if late.sum() < 2:
        every = int(points[0]) if len(points) == 1 else int(np.diff(points).min())
        raise UserError(
            f"{run_dir}: the last {last} training episodes hold {int(late.sum())} greedy "
            f"evaluation(s) (one every {every} episodes); pass --last {2 * every} or more"
        )
    final = float(means[late].mean())
    converged = math.nan
    if final > 0:
        converged = float(points[np.argmax(means >= fraction * final)])
    return {
        "final_return": final,
        "threshold": fraction * final,
        "convergence_episode": converged,
        "stability_variance": float(np.var(means[late], ddof=1)),
        "late_points": int(late.sum()),
        "episodes": episodes,
        "curve": {"after_episode": points.tolist(), "return": means.tolist()},
    }


def row_seeds(folder: Path, row: str) -> dict[int, Path]:
    """``{seed: run folder}`` of one row of a comparison folder (UserError if it has none)."""
    base = folder / "runs" / row
    runs = {int(p.name[5:]): p for p in base.glob("seed-*") if p.name[5:].isdigit()}
    if not runs:
        raise UserError(f"{base} holds no seed-K run; run qnm-hw compare --algos {row} first")
    return dict(sorted(runs.items()))


def mean_interval(v: np.ndarray) -> dict[str, Any]:
    """Mean over the finite values with its 95% t-interval."""
    v = np.asarray(v, dtype=np.float64)
    v = v[np.isfinite(v)]
    return {"n": len(v), "mean": float(v.mean()) if len(v) else math.nan, "ci95": t_interval(v)}


def paired_difference(a: np.ndarray, b: np.ndarray) -> dict[str, Any]:
    """``a - b`` by seed: mean, 95% t-interval and the exact Wilcoxon signed-rank test."""
    d = paired(a, b)
    return {**mean_interval(d), "wilcoxon": wilcoxon_exact(d)}


def analyse(folder: Path, rows: list[str], fraction: float, last: int) -> dict[str, Any]:
    """Per row and seed the values, per row their means, and the paired differences."""
    check_arguments(rows, fraction, last)
    per_seed = {
        row: {k: seed_values(p, fraction, last) for k, p in row_seeds(folder, row).items()}
        for row in rows
    }
    seeds = sorted(set(per_seed[rows[0]]) & set(per_seed[rows[1]]))
    a, b = ({q: np.array([per_seed[r][k][q] for k in seeds]) for q in QUANTITIES} for r in rows)
    return {
        "folder": folder.name,
        "rows": rows,
        "fraction": fraction,
        "last": last,
        "source": "greedy evaluations (eval.csv), mean return per evaluation point",
        "paired_seeds": seeds,
        "per_seed": per_seed,
        "summary": {
            row: {q: mean_interval([v[q] for v in per_seed[row].values()]) for q in QUANTITIES}
            for row in rows
        },
        "difference": {q: paired_difference(a[q], b[q]) for q in QUANTITIES},
    }


def check_arguments(rows: list[str], fraction: float, last: int) -> None:
    """Raise UserError unless two distinct rows, 0 < fraction <= 1 and last >= 2."""
    if len(rows) != 2 or rows[0] == rows[1]:
        raise UserError(f"--rows takes two different rows, e.g. vdn-snn,vdn-dqn; got {rows}")
    if not (math.isfinite(fraction) and 0.0 < fraction <= 1.0):
        raise UserError(f"--fraction must lie in (0, 1], got {fraction}")
    if last < 2:
        raise UserError(f"--last must be at least 2 training episodes, got {last}")


def _g(v: Any) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{v:.4g}"


def _interval(s: dict[str, Any]) -> str:
    lo, hi = s["ci95"]
    return f"{_g(s['mean'])} [{_g(lo)}, {_g(hi)}] (n {s['n']})"


def markdown(res: dict[str, Any]) -> str:
    """``learning_curves.md``: per-seed values, means with intervals, the paired differences."""
    a, b = res["rows"]
    lines = [
        f"# Learning curves: {a} vs {b}",
        "",
        f"From `{res['folder']}`: {res['source']}. Final return: the mean over the last "
        f"{res['last']} training episodes; convergence: the first evaluation at or above "
        f"{res['fraction']} x final (n/a where the final return is not positive); stability: "
        "the variance (ddof 1) of the same late points. [95% t-interval]; Wilcoxon: exact, "
        "two-sided, zeros dropped.",
        "",
        "| row | seed | final return | convergence episode | stability variance | late points |",
        "|---|---|---|---|---|---|",
    ]
    for row in res["rows"]:
        for k, v in res["per_seed"][row].items():
            lines.append(
                f"| {row} | {k} | {_g(v['final_return'])} | {_g(v['convergence_episode'])} | "
                f"{_g(v['stability_variance'])} | {v['late_points']} |"
            )
    lines += ["", f"| quantity | {a} | {b} | {a} - {b} (paired) | Wilcoxon p |"]
    lines.append("|---|---|---|---|---|")
    for q in QUANTITIES:
        d = res["difference"][q]
        lines.append(
            f"| {q} | {_interval(res['summary'][a][q])} | {_interval(res['summary'][b][q])} | "
            f"{_interval(d)} | {_g(d['wilcoxon']['p'])} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """``python -m bench.learning_curves DIR --rows A,B``; a bad input: one line, exit 2."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--rows", default="vdn-snn,vdn-dqn")
    ap.add_argument("--fraction", type=float, default=0.9)
    ap.add_argument("--last", type=int, default=20)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    rows = [r.strip() for r in args.rows.split(",") if r.strip()]
    try:
        res = analyse(args.folder, rows, args.fraction, args.last)
    except UserError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    text = markdown(res)
    save_report(args.out, "learning_curves", finite(res), text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
