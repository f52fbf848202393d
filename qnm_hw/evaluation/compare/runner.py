"""``qnm-hw compare``: every (algorithm, seed) as a run, then tables, tests, figure and summary.

Read top to bottom: :func:`plan_tasks` resolves and validates every run's config before any
compute is spent; :func:`run_comparison` hands the tasks to an executor
(:mod:`~qnm_hw.evaluation.compare.executors`) and then :func:`analyse`; :func:`analyse` reads the
run directories back (so it can also be rerun on its own over finished runs) and writes::

    DIR/
      runs/<algo>/seed-<k>/       normal run directories (resumable, locked, checkpointed)
      tables/<metric>.csv         per algorithm: n, mean, IQM, their 95% bootstrap CIs, std
      compare.json                every number: per-run values, summaries, tests
      compare.png                 the comparative figure, one panel per metric
      compare.md                  what the data says, losses of the reference included

Run k of every algorithm has master seed k, hence the same training and evaluation
environment seeds (:func:`qnm_hw.runs.driver.episode_seed`): runs with the same k are matched pairs
for the Wilcoxon tests. Every algorithm gets the same episode budget (``[train] episodes``).
The reference rows ``random`` and ``prior`` are always added.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from qnm_hw.agent.information import entropy_reduction_rate
from qnm_hw.algorithms.base import algorithm_names
from qnm_hw.core.atomic import write_bytes_atomic, write_json_atomic
from qnm_hw.core.config import load_config
from qnm_hw.core.errors import UserError
from qnm_hw.evaluation.compare.executors import EXECUTORS, Outcome, make_executor
from qnm_hw.evaluation.compare.figure import comparison_figure
from qnm_hw.evaluation.compare.statistics import holm, summarize, wilcoxon_paired
from qnm_hw.evaluation.compare.tasks import RunTask, check_compatible, run_task
from qnm_hw.runs.driver import with_settings

REFERENCE_ROWS = ("random", "prior")
MAX_SEEDS = 1000


@dataclass(frozen=True)
class Metric:
    """One compared quantity.

    Attributes:
        key: Name in tables and JSON.
        label: Axis/table label.
        source: ``eval`` (mean over the final evaluation's episodes) or ``train`` (computed
            from the training episodes).
        column: Column of ``eval.csv`` / ``metrics.csv`` it is read from.
        higher_is_better: Direction used when saying who wins.
        log_axis: Drawn on a log axis: positive values spanning orders of magnitude
            between algorithms (a small MLP's 0.1 ms beside the hybrid's 15 ms).
    """

    key: str
    label: str
    source: str
    column: str
    higher_is_better: bool
    log_axis: bool = False


METRICS: tuple[Metric, ...] = (
    Metric("return", "final evaluation return", "eval", "return", True),
    Metric("coverage", "coverage (fraction)", "eval", "coverage", True),
    Metric("violation_rate", "violation rate (per agent-step)", "eval", "violation_rate", False),
    Metric("js_diversity", "JS action diversity", "eval", "js_diversity", True),
    Metric("entropy_reduction", "entropy reduction rate", "train", "action_entropy", True),
    Metric(
        "energy_per_decision_j",
        "energy per decision (J, model)",
        "eval",
        "energy_per_decision_j",
        False,
        log_axis=True,
    ),
    Metric(
        "latency_ms", "decision latency (ms)", "eval", "decision_latency_ms", False, log_axis=True
    ),
)


class RunsFailed(UserError):
    """Some runs of a comparison failed (the others are kept; rerunning reuses them)."""

    exit_code = 1


# -- planning ---------------------------------------------------------------------------------
def parse_algos(text: str) -> list[str]:
    """``"hybrid,qmix"`` -> ``["hybrid", "qmix"]``, checked against the registered algorithms.

    Raises:
        UserError: an empty list or an unknown name (the message lists the known ones).
    """
    names = [a.strip() for a in text.split(",") if a.strip()]
    if not names:
        raise UserError("--algos is empty; give a comma-separated list such as hybrid,qmix,vdn")
    known = algorithm_names()
    unknown = [a for a in names if a not in known]
    if unknown:
        raise UserError(
            f"unknown algorithm(s) in --algos: {', '.join(unknown)}; choose from {', '.join(known)}"
        )
    return list(dict.fromkeys(names))


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def plan_tasks(
    algos: list[str],
    seeds: int,
    out: str | Path,
    *,
    preset: str | None = "demo",
    episodes: int | None = None,
    overrides: dict[str, Any] | None = None,
) -> list[RunTask]:
    """Every (algorithm, seed) run of the comparison, with its validated config.

    Args:
        algos: Algorithms to compare (the reference rows are appended).
        seeds: Runs per algorithm; run k has master seed k.
        out: Comparison folder.
        preset: ``demo`` or ``paper``.
        episodes: Training episodes of every run (default: the preset's).
        overrides: Further config table applied to every run (e.g. a small env in tests).

    Raises:
        UserError: bad seeds or any config error, before anything runs.
    """
    if not 1 <= seeds <= MAX_SEEDS:
        raise UserError(f"--seeds must be between 1 and {MAX_SEEDS}, got {seeds}")
    rows = list(dict.fromkeys([*algos, *REFERENCE_ROWS]))
    tasks = []
    for algo in rows:
        for k in range(seeds):
            run_dir = Path(out) / "runs" / algo / f"seed-{k}"
            data = _merge(overrides or {}, {"algo": algo, "seed": k, "out": str(run_dir)})
            if episodes is not None:
                data = _merge(data, {"train": {"episodes": episodes}})
            config = load_config(preset, overrides=data)
            # As train() will save it: with the algorithm's resolved settings, so a rerun matches.
            config = with_settings(config)
            tasks.append(RunTask(algo, k, str(run_dir), config.model_dump(mode="json")))
    return tasks


# -- running ----------------------------------------------------------------------------------
def run_comparison(
    algos: list[str],
    seeds: int,
    out: str | Path,
    *,
    preset: str | None = "demo",
    episodes: int | None = None,
    executor: str = "local",
    jobs: int | None = None,
    overrides: dict[str, Any] | None = None,
    on_result: Callable[[Outcome], None] | None = None,
    task_fn: Callable[[RunTask], dict[str, Any]] = run_task,
    on_plan: Callable[[list[RunTask]], None] | None = None,
) -> dict[str, Any]:
    """Run (or reuse) every run of the comparison, then :func:`analyse` it.

    Args:
        algos: Algorithms; the first of them is the reference of the paired tests unless
            ``hybrid`` is among them.
        seeds: Runs per algorithm.
        out: Comparison folder.
        preset: ``demo`` or ``paper``.
        episodes: Training episodes of every run.
        executor: ``local``, ``ray`` or ``sequential``.
        jobs: Parallel runs (default: the number of cores).
        overrides: Config table applied to every run.
        on_result: Called as each run finishes.
        task_fn: The worker function (tests wrap :func:`run_task`).
        on_plan: Called with every run's task once they are checked, before the first runs
            (the command line sizes its overall progress bar with it).

    Returns:
        The comparison's numbers (also written to ``compare.json``).

    Raises:
        UserError: bad input (before anything runs).
        RunsFailed: some runs failed; the message names them.
    """
    if executor not in EXECUTORS:
        raise UserError(f"unknown executor {executor!r}; choose one of local, ray, sequential")
    tasks = plan_tasks(algos, seeds, out, preset=preset, episodes=episodes, overrides=overrides)
    ex = make_executor(executor, jobs)
    for task in tasks:  # a folder holding other runs is refused before anything runs
        check_compatible(task)
    if on_plan is not None:
        on_plan(tasks)
    outcomes = ex.map(task_fn, tasks, on_result)
    failed = [o for o in outcomes if o.error is not None]
    if failed:
        names = "; ".join(f"{o.task.algo} seed {o.task.seed}: {o.error}" for o in failed[:5])
        raise RunsFailed(
            f"{len(failed)} of {len(tasks)} runs failed ({names}); fix the cause and rerun the "
            "same command (finished runs are reused, interrupted ones resume)"
        )
    rows = list(dict.fromkeys([*algos, *REFERENCE_ROWS]))
    reference = "hybrid" if "hybrid" in algos else algos[0]
    runs = [{**o.result, "attempts": o.attempts} for o in outcomes if o.result is not None]
    return analyse(out, rows, seeds, reference=reference, runs=runs)


# -- reading runs back ------------------------------------------------------------------------
def _read_rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        raise UserError(f"{path} is missing; rerun the comparison to finish that run")
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _num(value: str | None) -> float:
    try:
        return float(value) if value not in (None, "") else float("nan")
    except ValueError:
        return float("nan")


def run_metrics(run_dir: str | Path) -> dict[str, float]:
    """The compared metrics of one finished run (NaN where the algorithm has no such value)."""
    run_dir = Path(run_dir)
    evals = _read_rows(run_dir / "eval.csv")
    last = max(int(_num(r["after_episode"])) for r in evals)
    final = [r for r in evals if int(_num(r["after_episode"])) == last]
    train_rows = _read_rows(run_dir / "metrics.csv")
    out: dict[str, float] = {}
    for m in METRICS:
        if m.source == "train":
            h = [_num(r.get(m.column)) for r in train_rows]
            out[m.key] = entropy_reduction_rate(h)
        else:
            vals = np.array([_num(r.get(m.column)) for r in final])
            out[m.key] = float(vals.mean()) if np.isfinite(vals).all() else float("nan")
    return out


def collect(out: str | Path, algos: list[str], seeds: int) -> dict[str, dict[str, np.ndarray]]:
    """``values[algo][metric]``: one value per seed (index k = seed k)."""
    values: dict[str, dict[str, np.ndarray]] = {}
    for algo in algos:
        per_seed = [run_metrics(Path(out) / "runs" / algo / f"seed-{k}") for k in range(seeds)]
        values[algo] = {m.key: np.array([r[m.key] for r in per_seed]) for m in METRICS}
    return values


# -- analysis ---------------------------------------------------------------------------------
def analyse(
    out: str | Path,
    algos: list[str],
    seeds: int,
    *,
    reference: str,
    runs: list[dict[str, Any]] | None = None,
    bootstrap_reps: int = 2000,
    bootstrap_seed: int = 0,
) -> dict[str, Any]:
    """Tables, paired tests, figure, JSON and summary of finished runs.

    Args:
        out: Comparison folder (its ``runs/`` are read).
        algos: Rows of the comparison.
        seeds: Runs per algorithm.
        reference: The algorithm tested against every other row (the hybrid).
        runs: Per-run execution records to keep in the JSON.
        bootstrap_reps: Bootstrap resamples per interval.
        bootstrap_seed: Seed of the bootstrap (so the CIs are reproducible).
    """
    out = Path(out)
    values = collect(out, algos, seeds)
    summaries: dict[str, dict[str, Any]] = {}
    for m in METRICS:
        summaries[m.key] = {}
        for algo in algos:
            s = summarize(values[algo][m.key], reps=bootstrap_reps, seed=bootstrap_seed)
            summaries[m.key][algo] = None if s is None else s.to_dict()
    tests: dict[str, dict[str, Any]] = {}
    for m in METRICS:
        tests[m.key] = {}
        for algo in algos:
            if algo == reference:
                continue
            x, y = values[reference][m.key], values[algo][m.key]
            if not (np.isfinite(x).any() and np.isfinite(y).any()):
                tests[m.key][algo] = None
                continue
            tests[m.key][algo] = wilcoxon_paired(x, y).to_dict()
        present = [a for a, t in tests[m.key].items() if t is not None]
        for a, p in zip(present, holm([tests[m.key][a]["p_value"] for a in present]), strict=True):
            tests[m.key][a]["p_holm"] = p
    result = {
        "algos": algos,
        "reference": reference,
        "seeds": seeds,
        "metrics": [
            {
                "key": m.key,
                "label": m.label,
                "higher_is_better": m.higher_is_better,
                "log_axis": m.log_axis,
            }
            for m in METRICS
        ],
        "values": {a: {k: v.tolist() for k, v in d.items()} for a, d in values.items()},
        "summaries": summaries,
        "tests": tests,
        "bootstrap": {
            "reps": bootstrap_reps,
            "seed": bootstrap_seed,
            "confidence": 0.95,
            "method": "stratified percentile bootstrap over runs (rliable)",
        },
        "runs": runs or [],
    }
    for m in METRICS:
        write_bytes_atomic(out / "tables" / f"{m.key}.csv", _table_csv(m, algos, summaries))
    write_json_atomic(out / "compare.json", _json_safe(result))
    comparison_figure(result, out / "compare.png")
    write_bytes_atomic(out / "compare.md", summary_markdown(result).encode("utf-8"))
    return result


def _json_safe(obj: Any) -> Any:
    """NaN/inf (an algorithm without that quantity) -> null, so the JSON is standard."""
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def _table_csv(m: Metric, algos: list[str], summaries: dict[str, Any]) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(
        [
            "algo",
            "n",
            "mean",
            "mean_ci_low",
            "mean_ci_high",
            "iqm",
            "iqm_ci_low",
            "iqm_ci_high",
            "std",
        ]
    )
    for algo in algos:
        s = summaries[m.key][algo]
        if s is None:
            w.writerow([algo, 0, "", "", "", "", "", "", ""])
            continue
        w.writerow(
            [
                algo,
                s["n"],
                repr(s["mean"]),
                repr(s["mean_ci"][0]),
                repr(s["mean_ci"][1]),
                repr(s["iqm"]),
                repr(s["iqm_ci"][0]),
                repr(s["iqm_ci"][1]),
                repr(s["std"]),
            ]
        )
    return buf.getvalue().encode("utf-8")


def _fmt(v: float) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.4g}"


def _metric_tables(result: dict[str, Any], key: str, m: dict[str, Any]) -> list[str]:
    """One metric's summary table and its paired-test table (Markdown lines)."""
    ref, algos = result["reference"], result["algos"]
    lines: list[str] = []
    lines += [
        f"### {m['label']}",
        "",
        "| algorithm | n | mean [95% CI] | IQM [95% CI] |",
        "| --- | --- | --- | --- |",
    ]
    for algo in algos:
        s = result["summaries"][key][algo]
        if s is None:
            lines.append(f"| {algo} | 0 | n/a | n/a |")
            continue
        lines.append(
            f"| {algo} | {s['n']} | {_fmt(s['mean'])} [{_fmt(s['mean_ci'][0])}, "
            f"{_fmt(s['mean_ci'][1])}] | {_fmt(s['iqm'])} [{_fmt(s['iqm_ci'][0])}, "
            f"{_fmt(s['iqm_ci'][1])}] |"
        )
    lines += [
        "",
        f"Paired Wilcoxon signed-rank tests, {ref} vs each row:",
        "",
        "| vs | n | W | p | p (Holm) | rank-biserial r | median diff |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for algo, t in result["tests"][key].items():
        if t is None:
            lines.append(f"| {algo} | - | - | n/a | n/a | n/a | n/a |")
            continue
        lines.append(
            f"| {algo} | {t['n']} | {t['statistic']:.4g} | {t['p_value']:.3g} | "
            f"{t['p_holm']:.3g} | {t['rank_biserial']:+.2f} | {_fmt(t['median_difference'])} |"
        )
    lines.append("")
    return lines


def summary_markdown(result: dict[str, Any]) -> str:
    """``compare.md``: per-metric tables, the paired tests, and what they say (losses first)."""
    ref, algos, seeds = result["reference"], result["algos"], result["seeds"]
    metrics = {m["key"]: m for m in result["metrics"]}
    lines = [
        f"# Comparison: {ref} against {', '.join(a for a in algos if a != ref)}",
        "",
        f"{seeds} runs per algorithm; run k of every algorithm uses master seed k (the same "
        "training and evaluation environments), so runs with equal k are paired. Values are the "
        "final evaluation (mean over its episodes), except the entropy reduction rate, "
        "(H_first - H_last) / H_first of the training episodes' action entropy. IQM = "
        "interquartile mean; [low, high] = 95% stratified bootstrap CI (rliable). Energy is a "
        "model (qnm_hw.hardware.neuromorphic.energy), not a measurement; latency is the wall time "
        "of one decision of all agents on this machine.",
        "",
    ]
    wins, losses, ties = [], [], []
    for key, m in metrics.items():
        better = "higher" if m["higher_is_better"] else "lower"
        for algo, t in result["tests"][key].items():
            if t is None:
                continue
            a, b = result["summaries"][key][ref], result["summaries"][key][algo]
            diff = a["iqm"] - b["iqm"]
            ref_better = diff > 0 if m["higher_is_better"] else diff < 0
            text = (
                f"{m['label']} vs {algo}: IQM {_fmt(a['iqm'])} vs {_fmt(b['iqm'])} "
                f"({better} is better; Wilcoxon p = {t['p_value']:.3g}, Holm {t['p_holm']:.3g}, "
                f"rank-biserial r = {t['rank_biserial']:+.2f})"
            )
            if t["p_value"] >= 0.05 or diff == 0:
                ties.append(text)
            elif ref_better:
                wins.append(text)
            else:
                losses.append(text)
    lines += ["## What the data says", ""]
    lines += [f"**Where {ref} loses** (p < 0.05, unadjusted):", ""]
    lines += [f"- {t}" for t in losses] or ["- nowhere at this sample size."]
    lines += ["", f"**Where {ref} wins** (p < 0.05, unadjusted):", ""]
    lines += [f"- {t}" for t in wins] or ["- nowhere at this sample size."]
    lines += ["", "**No significant difference** (p >= 0.05):", ""]
    lines += [f"- {t}" for t in ties] or ["- none."]
    if seeds < 6:
        lines += [
            "",
            f"With {seeds} pairs the two-sided Wilcoxon test cannot reach p < 0.05 "
            "(its smallest p-value is 2 / 2^n); use --seeds 10 as the paper does.",
        ]
    lines += ["", "## Tables", ""]
    for key, m in metrics.items():
        lines += _metric_tables(result, key, m)
    lines += ["![comparison](compare.png)", ""]
    return "\n".join(lines)
