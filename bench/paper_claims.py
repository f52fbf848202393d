"""The paper's claims, each judged from the paper-scale comparison's own runs (issue 15).

Reads a comparison folder made by ``qnm-hw compare --preset paper ... --out DIR``: the hybrid's
finished runs (``DIR/runs/hybrid/seed-K/metrics.csv`` and ``eval.csv``) and, once written,
``DIR/compare.json`` (the paired Wilcoxon tests, Holm over the whole family). Writes
``bench/results/paper-compare/claims.{json,md}``; rerun it as more seeds finish.

Each claim's test and its verdict rule were written down before any of these runs' results
were read (95% t-intervals over seeds; a claim is *reproduced* or *refuted* only when the
interval is clear of the line, otherwise *inconclusive*):

* **violations near zero after ~80 episodes**: per seed, the mean violation rate of the greedy
  evaluations after episode 80 (10 episodes per point, on seeds disjoint from training).
  Near zero = at most the run's own cost budget ``safety.delta`` (0.02 in the paper preset):
  reproduced when the interval's upper end is at most delta, refuted when its lower end is
  above it.
* **KL(pi_quantum || pi_prior) falls**: per seed, the mean KL of the last 10 training episodes
  minus that of the first 10: reproduced when the interval lies below 0, refuted above 0.
* **spike entropy stays high**: per seed, the mean spike entropy (bits over the action
  groups; at most log2 of their number) of the last 10 training episodes, and its change from
  the first 10 episodes in which the network ran (after the prior's demonstrations). High = at
  least 75% of the maximum: reproduced when the final interval's lower end is at least that and
  the change's lower end is above -10% of the maximum; refuted when the final interval's upper
  end is below 75%. The same level and change on the greedy evaluations (no exploration, so the
  change is not the epsilon schedule's) are reported beside the verdict, not judged: they were
  added after the verdict had been read.
* **the hybrid beats QMIX, MAPPO, MADDPG and VDN+SNN on reward, p < 0.01**: the comparison's
  paired tests on evaluation return, Holm-adjusted over its whole family: reproduced when the
  hybrid's IQM is higher than each baseline's with adjusted p < 0.01 for all four; refuted when
  any of them is better with adjusted p < 0.05. The Lagrangian baselines (qmix-lag, mappo-lag)
  are reported beside them.
* **the hybrid beats them on diversity, p < 0.05**: the same rule on ``snd``, the behavioural
  diversity of the protocol's evaluation episodes on the training world: every agent's policy
  probed on the same observations, corrected for each policy's own sampling noise
  (:mod:`qnm_hw.runs.diversity`): reproduced when the hybrid is higher than each of the four
  with adjusted p < 0.05, refuted when any of them is higher with adjusted p < 0.05. It
  replaced two metrics that do not measure policy diversity: the across-agent JS divergence of
  action histograms (it credits a shared policy with the differences of its agents' states)
  and I(agent; action | situation) (the prior, one shared rule, scored 0.205 nats on it). The
  rule is the reward rule's; it was written after the hybrid's seed-0 values on both had been
  seen (while checking that re-evaluating a finished run reproduces its protocol).

Usage: ``.venv/bin/python -m bench.paper_claims [DIR] [--out OUT]`` (default ``runs/paper-compare``,
written to ``bench/results/paper-compare``).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import RESULTS, save_report
from bench.hybrid_experiment import finite, nanmean, t_interval
from qnm_hw.env.layout import N_ACTIONS
from qnm_hw.evaluation.compare.runner import RESULTS_FILE, ResultsLog, as_float, read_rows
from qnm_hw.evaluation.compare.tasks import PROTOCOL_FILES, is_finished
from qnm_hw.runs.driver import load_run_config

OUT = RESULTS / "paper-compare"
BASELINES = ("qmix", "mappo", "maddpg", "vdn-snn")
LAGRANGIAN = ("qmix-lag", "mappo-lag")
LOGGED = ("state_diversity", "js_diversity")  # protocol columns reported, never compared
WINDOW = 10  # training episodes averaged at each end of a curve
AFTER = 80  # "after ~80 episodes"
HIGH = 0.75  # "high" spike entropy, as a fraction of its maximum
FALL = 0.10  # the largest fall, as a fraction of the maximum, that still "stays"
CURVE_KEYS = ("violation_rate", "kl", "spike_entropy", "lagrange", "epsilon")
EVAL_KEYS = ("return", "violation_rate", "spike_entropy")  # greedy evaluation columns


def _rows(path: Path) -> list[dict[str, float]]:
    """A run's CSV as floats (an empty cell is NaN), read as the comparison reads it."""
    return [{k: as_float(v) for k, v in r.items()} for r in read_rows(path)]


def hybrid_runs(folder: Path) -> list[Path]:
    """The hybrid's finished runs in a comparison folder, by seed."""
    runs = sorted((folder / "runs" / "hybrid").glob("seed-*"), key=lambda p: int(p.name[5:]))
    return [p for p in runs if is_finished(p, load_run_config(p).train.episodes)]


def _interval(values: list[float]) -> dict[str, Any]:
    """Per-seed values with their mean and 95% t-interval over seeds."""
    mean, low, high = t_interval(values)
    return {"per_seed": values, "mean": mean, "ci": [low, high]}


def _verdict(reproduced: bool, refuted: bool) -> str:
    return "reproduced" if reproduced else "refuted" if refuted else "inconclusive"


def violations_claim(evals: list[list[dict[str, float]]], delta: float) -> dict[str, Any]:
    """Greedy-evaluation violation rate after episode AFTER (per seed) against the budget delta."""
    rates = [
        float(np.mean([r["violation_rate"] for r in rows if r["after_episode"] > AFTER]))
        for rows in evals
    ]
    res = _interval(rates)
    low, high = res["ci"]
    return {**res, "delta": delta, "verdict": _verdict(high <= delta, low > delta)}


def kl_claim(metrics: list[list[dict[str, float]]]) -> dict[str, Any]:
    """Last WINDOW training episodes' KL minus the first WINDOW's, per seed."""
    changes = []
    for rows in metrics:
        kl = [r["kl"] for r in rows]
        changes.append(float(np.mean(kl[-WINDOW:]) - np.mean(kl[:WINDOW])))
    res = _interval(changes)
    low, high = res["ci"]
    return {**res, "verdict": _verdict(high < 0, low > 0)}


def spike_entropy_claim(
    metrics: list[list[dict[str, float]]],
    n_groups: int,
    evals: list[list[dict[str, float]]] | None = None,
) -> dict[str, Any]:
    """Final spike entropy against HIGH x its maximum, and its change since the network ran.

    With ``evals``, the same two numbers on the greedy evaluations (the last point's episodes,
    and its change from the first point's) are reported beside them: at equal exploration (none),
    so the change is not the epsilon schedule's. They are not part of the verdict, whose rule was
    written on the training episodes before any run was read.
    """
    top = math.log2(n_groups)
    final, change = [], []
    for rows in metrics:
        h = [r["spike_entropy"] for r in rows]
        ran = [v for v in h if np.isfinite(v)]  # NaN while the prior demonstrates
        final.append(float(np.mean(ran[-WINDOW:])))
        change.append(float(np.mean(ran[-WINDOW:]) - np.mean(ran[:WINDOW])))
    end, moved = _interval(final), _interval(change)
    reproduced = end["ci"][0] >= HIGH * top and moved["ci"][0] > -FALL * top
    verdict = _verdict(reproduced, end["ci"][1] < HIGH * top)
    res = {"max_bits": top, "final": end, "change": moved, "verdict": verdict}
    if evals is not None:
        res["greedy"] = _greedy_entropy(evals)
    return res


def _greedy_entropy(evals: list[list[dict[str, float]]]) -> dict[str, Any]:
    """Per seed, the last evaluation point's mean spike entropy and its change from the first."""
    final, change = [], []
    for rows in evals:
        points = sorted({r["after_episode"] for r in rows})
        at = [
            nanmean([r["spike_entropy"] for r in rows if r["after_episode"] == e]) for e in points
        ]
        final.append(at[-1])
        change.append(at[-1] - at[0])
    return {"final": _interval(final), "change": _interval(change)}


def beats_claim(compare: dict[str, Any] | None, metric: str, alpha: float) -> dict[str, Any]:
    """The comparison's Holm-adjusted tests of the hybrid against each baseline on ``metric``.

    Reproduced when the hybrid's IQM is higher than each of :data:`BASELINES`' with adjusted
    p < ``alpha``; refuted when any of them is higher with adjusted p < 0.05.
    """
    if compare is None or compare.get("reference") != "hybrid":
        return {"verdict": "inconclusive", "why": "the comparison has not been analysed yet"}
    if metric not in compare["tests"]:
        return {"verdict": "inconclusive", "why": f"the comparison has no {metric} tests"}
    iqm = {a: s["iqm"] for a, s in compare["summaries"][metric].items() if s is not None}
    rows = {}
    for algo in BASELINES + LAGRANGIAN:
        t = compare["tests"][metric].get(algo)
        if t is not None:
            better = iqm["hybrid"] > iqm[algo]
            rows[algo] = {
                "iqm": iqm[algo],
                "p": t["p_value"],
                "p_holm": t["p_holm"],
                "hybrid_higher": better,
            }
    paper = [rows.get(a) for a in BASELINES]
    reproduced = all(r is not None and r["hybrid_higher"] and r["p_holm"] < alpha for r in paper)
    refuted = any(r is not None and not r["hybrid_higher"] and r["p_holm"] < 0.05 for r in paper)
    family = compare["correction"]["tests"]
    return {
        "metric": metric,
        "alpha": alpha,
        "hybrid_iqm": iqm["hybrid"],
        "vs": rows,
        "missing": [a for a in BASELINES if a not in rows],
        "family": family,
        "smallest_holm_p": min(1.0, family * 2.0 ** (1 - compare["seeds"])),
        "verdict": _verdict(reproduced, refuted),
    }


def logged_columns(folder: Path, rows: list[str]) -> dict[str, dict[str, float]]:
    """Per comparison row, the mean over its seeds of each :data:`LOGGED` column of the
    training-world protocol (the episodes compare reads), to show what those measures give a
    shared policy."""
    out: dict[str, dict[str, float]] = {key: {} for key in LOGGED}
    for row in rows:
        files = [s / PROTOCOL_FILES["eval"] for s in (folder / "runs" / row).glob("seed-*")]
        per_seed = [_rows(f) for f in files if f.is_file()]
        for key in LOGGED:
            if per_seed and all(key in rows[0] for rows in per_seed if rows):
                means = [nanmean([r[key] for r in rows]) for rows in per_seed if rows]
                out[key][row] = nanmean(means)
    return out


def run_minutes(folder: Path, rows: list[str]) -> dict[str, dict[str, float]]:
    """Per comparison row, the wall minutes of the runs trained in one attempt (status
    ``trained`` in the comparison's results log): min, median and max over those seeds.

    A run cut by a stop logs only the attempt that finished it (status ``resumed``), so its
    total is unknown and it is left out.
    """
    per_run = {
        (r["algo"], r["seed"]): r["wall_s"] / 60
        for r in ResultsLog(folder / RESULTS_FILE).read()
        if r["status"] == "trained" and r["algo"] in rows
    }
    out = {}
    for row in rows:
        minutes = [m for (a, _), m in per_run.items() if a == row]
        if minutes:
            out[row] = {
                "runs": len(minutes),
                "min": min(minutes),
                "median": float(np.median(minutes)),
                "max": max(minutes),
            }
    return out


def training_table(
    metrics: list[list[dict[str, float]]], evals: list[list[dict[str, float]]]
) -> list[dict[str, float]]:
    """Means over seeds of WINDOW-episode windows (every 50th, and the last), with the greedy
    evaluation after each window's last episode."""
    n = min(len(m) for m in metrics)
    rows = []
    for start in sorted({*range(0, n - WINDOW + 1, 50), n - WINDOW}):
        end = start + WINDOW
        row = {"first": start + 1, "last": end}
        for key in CURVE_KEYS:
            row[key] = nanmean([nanmean([r[key] for r in m[start:end]]) for m in metrics])
        for key in EVAL_KEYS:
            at = [nanmean([r[key] for r in e if r["after_episode"] == end]) for e in evals]
            row[f"eval_{key}"] = nanmean(at)
        rows.append(row)
    return rows


def claims(folder: Path) -> dict[str, Any]:
    """Every claim's numbers and verdict from the comparison folder."""
    runs = hybrid_runs(folder)
    if not runs:
        raise SystemExit(f"{folder} has no finished hybrid run yet; rerun when one has finished")
    path = folder / "compare.json"
    compare = json.loads(path.read_text()) if path.is_file() else None
    config = load_run_config(runs[0])
    rows = compare["algos"] if compare else []
    metrics = [_rows(run / "metrics.csv") for run in runs]
    evals = [_rows(run / "eval.csv") for run in runs]
    return {
        "seeds": [int(p.name[5:]) for p in runs],
        "episodes": config.train.episodes,
        "training": training_table(metrics, evals),
        "violations_after_80": violations_claim(evals, config.safety.delta),
        "kl_falls": kl_claim(metrics),
        "spike_entropy_high": spike_entropy_claim(metrics, N_ACTIONS, evals),
        "reward_p_0_01": beats_claim(compare, "return", 0.01),
        "diversity_p_0_05": beats_claim(compare, "snd", 0.05),
        "logged": logged_columns(folder, rows),
        "run_minutes": run_minutes(folder, rows),
    }


def _ci(res: dict[str, Any], spec: str = ".3g") -> str:
    low, high = res["ci"]
    return f"{res['mean']:{spec}} [{low:{spec}}, {high:{spec}}]"


def _seeds(res: dict[str, Any]) -> str:
    return " / ".join(f"{v:.3g}" for v in res["per_seed"])


def markdown(res: dict[str, Any]) -> str:
    """The claims table (one row per claim: what was measured, the numbers, the verdict)."""
    v, k, h, r, d = (
        res[x]
        for x in (
            "violations_after_80",
            "kl_falls",
            "spike_entropy_high",
            "reward_p_0_01",
            "diversity_p_0_05",
        )
    )
    rows = [
        (
            "violations near zero after ~80 episodes",
            f"greedy evaluation violation rate after episode {AFTER}, per seed {_seeds(v)}; "
            f"mean {_ci(v)} against delta = {v['delta']:g}",
            v["verdict"],
        ),
        (
            "KL(pi_quantum || pi_prior) falls",
            f"last {WINDOW} minus first {WINDOW} training episodes, per seed {_seeds(k)}; "
            f"mean {_ci(k)}",
            k["verdict"],
        ),
        (
            "spike entropy stays high",
            f"last {WINDOW} training episodes {_ci(h['final'])} bits of {h['max_bits']:.3g} "
            f"(high: >= {HIGH:.0%}); change since the network first ran {_ci(h['change'])}"
            + _greedy_text(h),
            h["verdict"],
        ),
        (
            "hybrid beats QMIX/MAPPO/MADDPG/VDN+SNN on reward, p < 0.01",
            _beats_text(r),
            r["verdict"],
        ),
        (
            "hybrid beats them on diversity, p < 0.05",
            _beats_text(d),
            d["verdict"],
        ),
    ]
    head = [
        "# The paper's claims at the paper preset",
        "",
        f"Hybrid runs: seeds {', '.join(map(str, res['seeds']))} ({res['episodes']} episodes "
        "each); intervals are 95% t-intervals over seeds. Rules: `bench/paper_claims.py`.",
        "",
        "| claim | measured | verdict |",
        "|---|---|---|",
    ]
    lines = head + [f"| {a} | {b} | {c} |" for a, b, c in rows]
    lines += [""] + _training_lines(res["training"])
    lines += [""] + _logged_lines(res.get("logged", {}))
    return "\n".join(lines + [""] + minutes_lines(res.get("run_minutes", {}))) + "\n"


def _section(title: str, note: str, columns: list[str], rows: list[list[str]]) -> list[str]:
    """A markdown section: its title, a note on what the table holds, the table."""
    head = ["## " + title, "", note, "", "| " + " | ".join(columns) + " |"]
    return head + ["|---" * len(columns) + "|"] + ["| " + " | ".join(r) + " |" for r in rows]


def minutes_lines(minutes: dict[str, dict[str, float]]) -> list[str]:
    """The markdown section of :func:`run_minutes` (none without runs)."""
    if not minutes:
        return []
    note = (
        "Minutes per run trained in one attempt (runs cut by a stop and resumed are left out: "
        "only their last attempt is logged), on this 2-core machine with two runs at a time "
        "beside other jobs; the evaluations during training and the protocol's included."
    )
    rows = [
        [row, str(m["runs"]), *(f"{m[k]:.2g}" for k in ("min", "median", "max"))]
        for row, m in sorted(minutes.items())
    ]
    return _section("Wall time of a run", note, ["row", "runs", "min", "median", "max"], rows)


def _logged_lines(logged: dict[str, dict[str, float]]) -> list[str]:
    names = sorted({row for values in logged.values() for row in values})
    if not names:
        return []
    note = (
        "Means over seeds of the training-world protocol episodes. Neither isolates policy "
        "diversity: the prior is one rule shared by every agent, and random is one shared "
        "uniform policy (the compared measure is `snd`)."
    )
    rows = [[row, *(f"{logged[k].get(row, math.nan):.3g}" for k in logged)] for row in names]
    return _section("Logged, not compared", note, ["row", *logged], rows)


def _training_lines(table: list[dict[str, float]]) -> list[str]:
    cols = [*CURVE_KEYS, *(f"eval_{k}" for k in EVAL_KEYS)]
    note = (
        "Training columns are means over the window's episodes (exploration on); `eval_*` is the "
        "greedy evaluation after its last episode (10 episodes, seeds disjoint from training)."
    )
    rows = [[f"{r['first']}-{r['last']}", *(f"{r[c]:.3g}" for c in cols)] for r in table]
    return _section("Training, mean over seeds", note, ["episodes", *cols], rows)


def _greedy_text(h: dict[str, Any]) -> str:
    if "greedy" not in h:
        return ""
    g = h["greedy"]
    return (
        f"; greedy evaluations (no exploration; reported, not judged): last point "
        f"{_ci(g['final'])} bits, change since the first point {_ci(g['change'])}"
    )


def _beats_text(r: dict[str, Any]) -> str:
    if "vs" not in r:
        return r["why"]
    parts = [f"{a}: IQM {t['iqm']:.3g}, Holm p {t['p_holm']:.3g}" for a, t in r["vs"].items()]
    missing = f"; not run yet: {', '.join(r['missing'])}" if r["missing"] else ""
    return (
        f"{r['metric']}: hybrid IQM {r['hybrid_iqm']:.3g}; "
        + "; ".join(parts)
        + missing
        + f" (family of {r['family']} tests: the smallest Holm p possible is "
        f"{r['smallest_holm_p']:.3g})"
    )


def main(argv: list[str] | None = None) -> None:
    """Judge the claims from a comparison folder and write ``claims.{json,md}``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", nargs="?", default="runs/paper-compare", type=Path)
    ap.add_argument("--out", type=Path, default=OUT, help=f"where to write (default {OUT})")
    args = ap.parse_args(argv)
    res = claims(args.folder)
    text = markdown(res)
    save_report(args.out, "claims", finite(res), text)
    print(text)


if __name__ == "__main__":
    main()
