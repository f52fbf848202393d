"""``report.md`` and the figures of a run, regenerated from the run directory alone."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from qnm_hw.agent.information import entropy_reduction_rate
from qnm_hw.core.atomic import write_bytes_atomic
from qnm_hw.env import plotting
from qnm_hw.evaluation import plots
from qnm_hw.evaluation.plots import plot_causal_graph
from qnm_hw.runs.driver import episode_seed, load_run_config, make_env

FIGURES = "figures"
SUMMARY_KEYS = (
    ("return", "mean return per agent"),
    ("coverage", "coverage fraction"),
    ("violation_rate", "violations per agent-step"),
    ("collisions", "collisions"),
    ("kl", "KL(pi_quantum || pi_prior)"),
    ("spike_entropy", "output spike entropy (bits)"),
    ("action_entropy", "action entropy (nats)"),
    ("js_diversity", "JS action diversity (nats)"),
    ("mutual_info", "I(O; A) (nats)"),
    ("failovers", "failovers to the prior"),
    ("guard_interventions", "spiking-guard interventions"),
    ("mask_interventions", "amplitude-masking interventions"),
    ("fusion_overrides", "fusion overrides"),
    ("smoothing_interventions", "smoothing interventions"),
    ("lagrange", "Lagrange multiplier"),
    ("shots", "shots spent"),
    ("energy_per_decision_j", "modelled energy per decision (J)"),
    ("quantum_latency_ms", "quantum latency per decision (ms)"),
    ("neuro_latency_ms", "spiking latency per decision (ms)"),
)


def _fmt(v: float) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    if float(v).is_integer() and abs(v) < 1e15:
        return str(int(v))  # counts (shots, collisions) as integers, never 2e+04
    if v != 0 and (abs(v) < 1e-3 or abs(v) >= 1e5):
        return f"{v:.3e}"
    return f"{v:.4g}"


ReportProgress = Callable[[str, int, int, dict[str, float]], None]
"""(``reporting``, figure groups drawn, groups in all, {}): at the start and after each group."""

_GROUPS = 3  # figure groups: training curves, the trace's figures, the causal graph


def make_figures(
    run_dir: Path, config: Any, progress: ReportProgress | None = None
) -> list[tuple[str, str]]:
    """Draw every figure the run's files allow; returns (file, caption) pairs."""

    def step(done: int) -> None:
        if progress is not None:
            progress("reporting", done, _GROUPS, {})

    step(0)
    out = run_dir / FIGURES
    train = plots.read_csv(run_dir / "metrics.csv")
    evals = plots.read_csv(run_dir / "eval.csv")
    figs: list[tuple[str, str]] = []
    if "episode" in train:
        ep = train["episode"] + 1
        if "kl" in train:
            plots.line_plot(
                ep,
                {"train": train["kl"]},
                title="KL(pi_quantum || pi_prior)",
                ylabel="KL (nats)",
                path=out / "kl_divergence.png",
            )
            figs.append(
                ("kl_divergence.png", "KL divergence of the quantum planner from the prior")
            )
        plots.line_plot(
            ep,
            {"train": train["violation_rate"]},
            title="Safety violations",
            ylabel="violations per agent-step",
            path=out / "safety_violations.png",
            hline=(config.safety.delta, f"delta = {config.safety.delta}"),
        )
        figs.append(("safety_violations.png", "Violation rate per episode with the delta line"))
        if "spike_entropy" in train:
            plots.line_plot(
                ep,
                {"train": train["spike_entropy"]},
                title="Spike entropy",
                ylabel="bits",
                path=out / "spike_entropy.png",
            )
            figs.append(("spike_entropy.png", "Spike entropy of the output layer per episode"))
        series = {"train return": train["return"]}
        plots.line_plot(
            ep,
            series,
            title="Training curve",
            ylabel="mean return per agent",
            path=out / "training_curve.png",
        )
        figs.append(("training_curve.png", "Mean return per agent per training episode"))
        cov = {"train": train["coverage"]}
        if "after_episode" in evals:
            plots.line_plot(
                evals["after_episode"],
                {"eval": evals["coverage"]},
                title="Coverage (evaluation)",
                ylabel="coverage fraction",
                path=out / "eval_coverage.png",
            )
            figs.append(("eval_coverage.png", "Coverage in evaluation without exploration"))
        plots.line_plot(
            ep,
            cov,
            title="Coverage (training)",
            ylabel="coverage fraction",
            path=out / "coverage.png",
        )
        figs.append(("coverage.png", "Coverage fraction per training episode"))
    step(1)
    trace_path = run_dir / "trace.npz"
    if trace_path.is_file():
        with np.load(trace_path, allow_pickle=False) as tr:
            trace = {k: tr[k] for k in tr.files}
        figs += _trace_figures(trace, config, out)
    step(2)
    graph = run_dir / "causal_graph.json"
    if graph.is_file():
        plot_causal_graph(json.loads(graph.read_text()), out / "causal_graph.png")
        figs.append(("causal_graph.png", "Causal decision graph from counterfactual interventions"))
    step(3)
    return figs


def _trace_figures(trace: dict[str, np.ndarray], config: Any, out: Path) -> list[tuple[str, str]]:
    figs = []
    env = make_env(config)
    env.reset(seed=episode_seed(config.seed, 0, evaluation=True))
    if "positions" in trace:
        plotting.plot_trajectories(trace["positions"], env, out / "trajectories.png")
        figs.append(
            ("trajectories.png", f"Trajectories of all agents over {len(trace['positions'])} steps")
        )
    if "visit_counts" in trace:
        plotting.plot_coverage_heatmap(trace["visit_counts"], env, out / "coverage_heatmap.png")
        figs.append(("coverage_heatmap.png", "Coverage heatmap of the evaluation episode"))
    if "raster" in trace:
        raster = trace["raster"]
        plots.spike_raster(
            raster[0, 0],
            config.neuro.dt,
            out / "spike_raster.png",
            "Hidden-layer spikes of agent 0, first decision",
        )
        figs.append(("spike_raster.png", "Spike raster of one decision window"))
    env.close()
    return figs


def write_report(run_dir: str | Path, progress: ReportProgress | None = None) -> Path:
    """Regenerate every figure and ``report.md`` of a run directory."""
    run_dir = Path(run_dir)
    config = load_run_config(run_dir)
    figs = make_figures(run_dir, config, progress)
    evals = plots.read_csv(run_dir / "eval.csv")
    train = plots.read_csv(run_dir / "metrics.csv")
    lines = [
        f"# qnm-hw run report: `{run_dir.name}`",
        "",
        f"Algorithm `{config.algo}`, quantum backend `{config.quantum.backend}`, neuromorphic "
        f"backend `{config.neuro.backend}`, preset `{config.preset}`, seed {config.seed}, "
        f"{config.env.n_agents} agents in a {'x'.join(map(str, config.env.size))} forest, "
        f"{config.train.episodes} training episodes.",
        "",
        "## Summary",
        "",
        "| metric | first training episode | last training episode | final evaluation |",
        "|---|---|---|---|",
    ]
    for key, label in SUMMARY_KEYS:
        if key not in train and key not in evals:
            continue
        first = train[key][0] if key in train and len(train[key]) else float("nan")
        last = train[key][-1] if key in train and len(train[key]) else float("nan")
        final = evals[key][-1] if key in evals and len(evals[key]) else float("nan")
        lines.append(f"| {label} | {_fmt(first)} | {_fmt(last)} | {_fmt(final)} |")
    lines += ["", f"Safety threshold delta = {config.safety.delta} violations per agent-step."]
    if "action_entropy" in train and len(train["action_entropy"]) > 1:
        rate = entropy_reduction_rate(train["action_entropy"])
        lines.append(f"Action-entropy reduction rate over training: {_fmt(rate)}.")
    lines.append("")
    lines += ["## Figures", ""]
    for name, caption in figs:
        lines += [f"### {caption}", "", f"![{caption}]({FIGURES}/{name})", ""]
    lines += [
        "## Files",
        "",
        "`config.toml` (resolved config), `metrics.csv` (one row per training episode), "
        "`eval.csv` (evaluations without exploration), `trace.npz` (per-step decision trace of "
        "the final evaluation), `causal_graph.json`, `checkpoints/` (verified, atomic).",
        "",
        f"Regenerate with `qnm-hw report --run {run_dir}`.",
        "",
    ]
    return write_bytes_atomic(run_dir / "report.md", "\n".join(lines).encode("utf-8"))
