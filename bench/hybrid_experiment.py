"""Issue 12's experiment: does the hybrid learn at the paper preset? Resumable, stage by stage.

Stages (``--stage``; ``all`` runs them in order; every stage can be rerun and extended):

* ``train``: the hybrid on the paper preset for each seed (``--episodes`` per run), as normal
  run directories under ``--work`` (``hybrid/seed-K``): a finished run is reused, a partial
  one resumes from its newest verified checkpoint
  (:func:`qnm_hw.evaluation.compare.tasks.run_task`).
* ``evaluate``: per seed, on the *same* evaluation episodes (the run's evaluation seeds,
  disjoint from its training seeds, ``train.eval_episodes`` of them): the trained hybrid
  (its final evaluation), its own untrained network and planner, the uniform-random policy
  and the repaired rule-based prior. Paired by seed and episode.
* ``ablate``: each ablation (``--ablations``) trained like the hybrid and compared with it
  on its final evaluation, paired by seed: the difference and a 95% t-interval over seeds.

Writes ``bench/results/hybrid/experiment.{json,md}`` and ``who_decided.png`` after every
stage, from whatever has finished. Usage (a few hours on 2 busy cores)::

    nice -n 10 nohup .venv/bin/python -m bench.hybrid_experiment --stage all \\
        --seeds 0,1,2 --episodes 50 > runs/issue12/log.txt 2>&1 &
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import RESULTS, machine
from qnm_hw.core.atomic import write_bytes_atomic, write_json_atomic
from qnm_hw.core.config import load_config
from qnm_hw.hybrid.config import ABLATIONS, ablation_overrides
from qnm_hw.runs.driver import with_settings

OUT = RESULTS / "hybrid"
KEYS = (
    "return",
    "coverage",
    "violation_rate",
    "decided_neuro",
    "failover_rate",
    "neuro_failover_rate",
    "quantum_failover_rate",
    "violations_velocity",
    "violations_collision",
)
#: Failover counters (per agent-step) and the rate each becomes.
RATES = {
    "failovers": "failover_rate",
    "neuro_failovers": "neuro_failover_rate",
    "quantum_failovers": "quantum_failover_rate",
}


PRESET = {"name": "paper"}  # --preset (demo for a smoke run of this script)


def _config(work: Path, row: str, seed: int, episodes: int, ablations: list[str]) -> Any:
    """A run's config as training saves it (the algorithm's resolved settings included), so
    that a rerun of a stage reuses or resumes a run it finds instead of refusing it."""
    data = ablation_overrides(ablations)
    data.update(seed=seed, out=str(work / row / f"seed-{seed}"), train={"episodes": episodes})
    return with_settings(load_config(PRESET["name"], overrides=data))


def _train(work: Path, row: str, seed: int, episodes: int, ablations: list[str]) -> Path:
    from qnm_hw.evaluation.compare.tasks import RunTask, run_task

    cfg = _config(work, row, seed, episodes, ablations)
    task = RunTask(row, seed, cfg.out, cfg.model_dump(mode="json"))
    res = run_task(task)
    print(f"{row} seed {seed}: {res['status']} ({res['wall_s']:.0f} s)", flush=True)
    return Path(cfg.out)


def _finished(run_dir: Path, episodes: int) -> bool:
    from qnm_hw.evaluation.compare.tasks import is_finished

    return run_dir.is_dir() and is_finished(run_dir, episodes)


def _read(path: Path) -> list[dict[str, float]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return [{k: _num(v) for k, v in r.items()} for r in csv.DictReader(fh)]


def _num(v: str) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def _with_rates(rows: list[dict[str, float]], config: Any) -> list[dict[str, float]]:
    steps = config.env.n_agents * config.env.max_cycles
    return [
        {**r, **{rate: r.get(k, float("nan")) / steps for k, rate in RATES.items()}} for r in rows
    ]


def final_eval(run_dir: Path, config: Any) -> list[dict[str, float]]:
    """The run's last evaluation point (its ``eval_episodes`` rows)."""
    rows = _read(run_dir / "eval.csv")
    last = max(r["after_episode"] for r in rows)
    return _with_rates([r for r in rows if r["after_episode"] == last], config)


def evaluate_policy(config: Any, algo_name: str) -> list[dict[str, float]]:
    """An untrained algorithm on the config's evaluation episodes (no training at all)."""
    from qnm_hw.runs.driver import env_spec, evaluate_episodes, make_algorithm, make_env

    cfg = config.model_copy(update={"algo": algo_name})
    env = make_env(cfg)
    algo = make_algorithm(cfg, env_spec(env))
    try:
        rows, _ = evaluate_episodes(env, algo, cfg, after_episode=0)
    finally:
        algo.close()
        env.close()
    return _with_rates(rows, cfg)


def _mean(rows: list[dict[str, float]], key: str) -> float:
    vals = [r.get(key, float("nan")) for r in rows]
    return float(np.mean(vals)) if vals else float("nan")


def t_interval(diffs: list[float]) -> tuple[float, float, float]:
    """Mean and 95% t-interval of paired differences (NaN bounds for fewer than 2)."""
    from scipy import stats

    d = np.asarray(diffs, dtype=float)
    m = float(d.mean()) if len(d) else float("nan")
    if len(d) < 2:
        return m, float("nan"), float("nan")
    h = float(stats.t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / math.sqrt(len(d)))
    return m, m - h, m + h


def stage_evaluate(work: Path, seeds: list[int], episodes: int) -> dict[str, Any]:
    """Trained hybrid vs its untrained self, random and the prior, per seed (same episodes)."""
    out: dict[str, Any] = {}
    for seed in seeds:
        cfg = _config(work, "hybrid", seed, episodes, [])
        run_dir = Path(cfg.out)
        if not _finished(run_dir, episodes):
            continue
        path = work / "evaluations" / f"seed-{seed}.json"
        if path.is_file():
            import json

            out[str(seed)] = json.loads(path.read_text())
            continue
        rows = {"trained": final_eval(run_dir, cfg)}
        for name, algo in (("untrained", "hybrid"), ("random", "random"), ("prior", "prior")):
            rows[name] = evaluate_policy(cfg, algo)
        summary = {name: {k: _mean(r, k) for k in KEYS} for name, r in rows.items()}
        summary["episodes"] = len(rows["trained"])
        # Per evaluation episode (the same episodes for every policy): for paired intervals.
        summary["per_episode"] = {
            name: {k: [row.get(k, float("nan")) for row in r] for k in KEYS}
            for name, r in rows.items()
        }
        write_json_atomic(path, finite(summary))
        out[str(seed)] = summary
        print(f"evaluated seed {seed}: {summary}", flush=True)
    return out


def training_curves(work: Path, seeds: list[int], episodes: int) -> dict[str, Any]:
    """Who decided, failovers, KL to the prior, spike entropy, violations per training episode."""
    curves = {}
    for seed in seeds:
        cfg = _config(work, "hybrid", seed, episodes, [])
        path = Path(cfg.out) / "metrics.csv"
        if not path.is_file():
            continue
        rows = _with_rates(_read(path), cfg)
        curves[str(seed)] = {
            k: [r.get(k, float("nan")) for r in rows]
            for k in ("decided_neuro", "decided_plan", "decided_prior", "decided_explore")
            + ("decided_shield", "kl", "spike_entropy", "violation_rate")
        } | {
            **{rate: [r[rate] for r in rows] for rate in RATES.values()},
            "demo_episodes": cfg.neuro.demo_episodes,
            "evaluations": _eval_points(Path(cfg.out), cfg),
        }
    return curves


def _eval_points(run_dir: Path, config: Any) -> dict[str, list[float]]:
    """Means per in-training evaluation point (exploration off): failovers, who decided."""
    path = run_dir / "eval.csv"
    if not path.is_file():
        return {}
    rows = _with_rates(_read(path), config)
    points = sorted({r["after_episode"] for r in rows})
    keys = ("decided_neuro", *RATES.values(), "violation_rate", "return")
    at = {p: [r for r in rows if r["after_episode"] == p] for p in points}
    return {"after_episode": points} | {k: [_mean(at[p], k) for p in points] for k in keys}


def stage_ablate(work: Path, seeds: list[int], episodes: int, names: list[str]) -> dict[str, Any]:
    """Paired differences (ablation - hybrid) of the final evaluation, per ablation."""
    out: dict[str, Any] = {}
    for name in names:
        per_seed = {}
        for seed in seeds:
            run_dir = _config(work, f"hybrid~{name}", seed, episodes, [name]).out
            base_dir = _config(work, "hybrid", seed, episodes, []).out
            if not (_finished(Path(run_dir), episodes) and _finished(Path(base_dir), episodes)):
                continue
            cfg = _config(work, "hybrid", seed, episodes, [])
            a, b = final_eval(Path(run_dir), cfg), final_eval(Path(base_dir), cfg)
            per_seed[str(seed)] = {k: _mean(a, k) - _mean(b, k) for k in KEYS}
        out[name] = ablation_row(per_seed, KEYS)
    holm_over_family(out)
    return out


def ablation_row(per_seed: dict[str, dict[str, float]], keys: tuple[str, ...]) -> dict[str, Any]:
    """One ablation's per-seed differences: mean and 95% t-interval per key, and the paired
    t-test's p for each of :data:`ABLATION_METRICS` (before the family's Holm adjustment)."""
    diffs = {k: t_interval([v[k] for v in per_seed.values()]) for k in keys}
    p = {k: t_test_p([v[k] for v in per_seed.values()]) for k in ABLATION_METRICS}
    return {"seeds": sorted(per_seed, key=int), "per_seed": per_seed, "diff": diffs, "p": p}


#: The metrics of the ablation table: one family of tests (ablations x these), Holm-adjusted.
ABLATION_METRICS = ("return", "violation_rate", "coverage")


def t_test_p(diffs: list[float]) -> float:
    """Two-sided paired t-test p-value over seeds (NaN for fewer than 2 or no spread)."""
    from scipy import stats

    d = np.asarray(diffs, dtype=float)
    if len(d) < 2 or not np.isfinite(d).all() or d.std(ddof=1) == 0:
        return float("nan")
    return float(stats.ttest_1samp(d, 0.0).pvalue)


def holm_over_family(out: dict[str, Any]) -> None:
    """Holm-adjust every (ablation, metric) p-value over the whole table, in place."""
    from qnm_hw.evaluation.compare.statistics import holm

    keys = [(n, k) for n, a in out.items() for k in ABLATION_METRICS if math.isfinite(a["p"][k])]
    adjusted = holm([out[n]["p"][k] for n, k in keys]) if keys else []
    for (n, k), q in zip(keys, adjusted, strict=True):
        out[n].setdefault("p_holm", {})[k] = q


def finite(obj: Any) -> Any:
    """``obj`` with every non-finite float as None (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _f(v: Any, spec: str = ".3g") -> str:
    return (
        "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)
    )


def write_results(result: dict[str, Any], out: Path = OUT) -> None:
    """The json, the markdown table and the who-decided figure, from what has finished."""
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "experiment.json", finite(result))
    write_bytes_atomic(out / "experiment.md", markdown(result).encode())
    curves = result.get("curves", {})
    if curves:
        from qnm_hw.evaluation import plots

        n = min(len(c["decided_neuro"]) for c in curves.values())
        ep = np.arange(1, n + 1)
        mean = lambda k: np.nanmean([c[k][:n] for c in curves.values()], axis=0)  # noqa: E731
        plots.line_plot(
            ep,
            {
                "spiking network": mean("decided_neuro"),
                "plan suggestion": mean("decided_plan"),
                "prior": mean("decided_prior"),
                "exploration": mean("decided_explore"),
                "shield": mean("decided_shield"),
                "failovers per decision (network undecided)": mean("neuro_failover_rate"),
                "failovers per decision (flat plan)": mean("quantum_failover_rate"),
            },
            title=f"Who decided ({result['preset']} preset, mean of seeds {', '.join(curves)})",
            ylabel="share of final actions",
            path=out / "who_decided.png",
        )


def markdown(res: dict[str, Any]) -> str:
    """The result as markdown tables."""
    lines = [
        f"# Issue 12 experiment: the hybrid at the {res['preset']} preset",
        "",
        f"{res['preset']} preset, {res['episodes']} training episodes per run, "
        f"seeds {res['seeds']}; "
        "evaluation on the run's evaluation seeds (disjoint from training), the same episodes "
        "for every policy of a seed. Command: `python -m bench.hybrid_experiment "
        f"--preset {res['preset']} --stage all --seeds {','.join(map(str, res['seeds']))} "
        f"--episodes {res['episodes']}`.",
    ]
    lines += _table_head(
        "Final evaluation, per seed (mean over the evaluation episodes)",
        ["seed", "policy", "return", "coverage", "violation rate", "network decided"]
        + ["failovers", "network-undecided failovers", "flat-plan failovers"]
        + ["velocity violations per episode", "collisions per episode"],
    )
    for seed, s in res.get("evaluate", {}).items():
        for name in ("trained", "untrained", "random", "prior"):
            v = s[name]
            cells = [_f(v.get(k), ".4g") for k in KEYS]
            lines.append(f"| {seed} | {name} | " + " | ".join(cells) + " |")
    lines += _paired_lines(res.get("evaluate", {}))
    lines += _table_head(
        "Training: who decided (last 10 episodes, per seed)",
        ["seed", "network", "plan", "prior", "exploration", "shield"]
        + ["network-undecided failovers per decision", "flat-plan failovers per decision"],
    )
    for seed, c in res.get("curves", {}).items():
        lines.append(_training_row(seed, c))
    lines += _paper_curve_lines(res.get("curves", {}))
    lines += _eval_point_lines(res.get("curves", {}))
    lines += ["", "## Ablations: ablated minus full hybrid, final evaluation", ""]
    return "\n".join(lines + ablation_lines(res.get("ablate", {}))) + "\n"


def ablation_lines(ablate: dict[str, Any]) -> list[str]:
    """The ablation table: each row's differences with their intervals and Holm p."""
    lines = [
        "Mean over seeds of the per-seed difference, its 95% t-interval over seeds (unadjusted) "
        "and the paired t-test's p-value Holm-adjusted over the whole table (every ablation x "
        "return, violation rate, coverage).",
        "",
        "| ablation | seeds | return [95% CI] (Holm p) | violation rate [95% CI] (Holm p) "
        "| coverage [95% CI] (Holm p) |",
    ]
    lines += ["|---|---|---|---|---|"]
    for name, a in ablate.items():
        holm_p = a.get("p_holm", {})
        cell = {
            k: "{} [{}, {}]".format(*(_f(x) for x in a["diff"][k]))
            + f" ({_f(holm_p.get(k), '.2g')})"
            for k in ABLATION_METRICS
        }
        lines.append(
            f"| {name} | {','.join(a['seeds']) or 'none finished'} | {cell['return']} | "
            f"{cell['violation_rate']} | {cell['coverage']} |"
        )
    return lines


def _training_row(seed: str, c: dict[str, Any]) -> str:
    """Who decided in the last 10 training episodes; failovers against the first 5 RL ones."""
    last = {k: _f(nanmean(v[-10:])) for k, v in c.items() if isinstance(v, list)}
    demo = int(c.get("demo_episodes", 0))

    def trend(key: str) -> str:
        rl = c[key][demo:]
        return f"{last[key]} (first 5 RL episodes: {_f(nanmean(rl[:5]))})"

    return (
        f"| {seed} | {last['decided_neuro']} | {last['decided_plan']} | "
        f"{last['decided_prior']} | {last['decided_explore']} | "
        f"{last.get('decided_shield', 'n/a')} | {trend('neuro_failover_rate')} | "
        f"{trend('quantum_failover_rate')} |"
    )


def nanmean(values: Any) -> float:
    """Mean of the finite values (NaN when there are none: a demonstration-only stretch)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if len(v) else float("nan")


def _table_head(title: str, columns: list[str]) -> list[str]:
    """A markdown section title and table header."""
    return ["", f"## {title}", "", "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]


def _paper_curve_lines(curves: dict[str, Any]) -> list[str]:
    """The paper's training claims (KL falls, spike entropy stays high): first vs last 5."""
    lines = _table_head(
        "Training: the paper's curves (mean of the first 5 vs the last 5 episodes)",
        [
            "seed",
            "KL(pi_quantum \\|\\| pi_prior)",
            "spike entropy (bits)",
            "training violation rate",
        ],
    )
    for seed, c in curves.items():
        cells = []
        for k in ("kl", "spike_entropy", "violation_rate"):
            v = np.asarray(c.get(k, []), dtype=float)
            first, last = nanmean(v[:5]), nanmean(v[-5:])
            cells.append(f"{_f(first)} -> {_f(last)}")
        lines.append(f"| {seed} | " + " | ".join(cells) + " |")
    return lines


def _eval_point_lines(curves: dict[str, Any]) -> list[str]:
    """Failovers and who decided at each in-training evaluation point (exploration off)."""
    lines = _table_head(
        "Evaluation points during training (exploration off, the same evaluation episodes)",
        ["seed", "after episode", "network decided", "failovers", "network-undecided failovers"]
        + ["flat-plan failovers", "violation rate", "return"],
    )
    keys = ("decided_neuro", *RATES.values(), "violation_rate", "return")
    for seed, c in curves.items():
        ev = c.get("evaluations", {})
        for i, after in enumerate(ev.get("after_episode", [])):
            cells = " | ".join(_f(ev[k][i]) for k in keys)
            lines.append(f"| {seed} | {int(after)} | {cells} |")
    return lines


def _paired_lines(evaluate: dict[str, Any]) -> list[str]:
    """Trained minus each reference policy per seed: mean and 95% t-interval over episodes.

    Failovers only against the untrained network (random and the prior have none): how far
    training brought them down at evaluation, where exploration is off for both.
    """
    lines = _table_head(
        "Trained hybrid minus each policy, paired by evaluation episode (95% t-interval)",
        ["seed", "against", "return", "violation rate", "failovers per decision"],
    )
    for seed, s in evaluate.items():
        per = s.get("per_episode")
        if not per:
            continue
        for name in ("untrained", "random", "prior"):
            cells = []
            for k in ("return", "violation_rate", "failover_rate"):
                if name != "untrained" and k == "failover_rate":
                    cells.append("")
                    continue
                d = np.subtract(per["trained"][k], per[name][k]).tolist()
                cells.append("{} [{}, {}]".format(*(_f(x) for x in t_interval(d))))
            lines.append(f"| {seed} | {name} | " + " | ".join(cells) + " |")
    return lines


def main(argv: list[str] | None = None) -> None:
    """Run the requested stages; results are rewritten after each."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stage", choices=("train", "evaluate", "ablate", "all"), default="all")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--ablations", default=",".join(ABLATIONS))
    ap.add_argument("--work", type=Path, default=Path("runs/issue12"))
    ap.add_argument("--preset", default="paper", help="demo: a smoke run of this script")
    args = ap.parse_args(argv)
    PRESET["name"] = args.preset
    seeds = [int(s) for s in args.seeds.split(",")]
    names = [a for a in args.ablations.split(",") if a]
    result: dict[str, Any] = {
        "preset": args.preset,
        "seeds": seeds,
        "episodes": args.episodes,
        "machine": machine(),
    }

    def save() -> None:
        result["curves"] = training_curves(args.work, seeds, args.episodes)
        result["evaluate"] = stage_evaluate(args.work, seeds, args.episodes)
        result["ablate"] = stage_ablate(args.work, seeds, args.episodes, names)
        write_results(result, OUT if args.preset == "paper" else args.work / "results")

    if args.stage in ("train", "all"):
        for seed in seeds:
            _train(args.work, "hybrid", seed, args.episodes, [])
            save()
    if args.stage in ("evaluate", "all"):
        save()
    if args.stage in ("ablate", "all"):
        for name in names:
            for seed in seeds:
                _train(args.work, f"hybrid~{name}", seed, args.episodes, [name])
                save()
    save()


if __name__ == "__main__":
    main()
