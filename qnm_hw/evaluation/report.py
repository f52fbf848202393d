"""``report.md`` and the figures of a run, regenerated from the run directory alone."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from qnm_hw.algorithms.registry import load_algorithm
from qnm_hw.core.atomic import load_npz_bytes, read_regular, read_text_regular, write_bytes_atomic
from qnm_hw.core.parsing import loads_json
from qnm_hw.env import plotting
from qnm_hw.env.layout import ACTIONS, N_ACTIONS
from qnm_hw.evaluation import plots
from qnm_hw.evaluation.plots import plot_causal_graph
from qnm_hw.metrics.information import entropy_reduction_rate
from qnm_hw.runs.directory import RunDirectory
from qnm_hw.runs.driver import episode_seed, load_run_config, make_env

#: Largest decision trace (``trace.npz``, uncompressed) or causal graph a report reads.
MAX_TRACE_BYTES = 1 << 30

FIGURES = "figures"
#: The planner's KL from the prior, in mathtext (figure titles).
KL_MATH = r"$D_{\mathrm{KL}}(\pi_{\mathrm{quantum}} \,\|\, \pi_{\mathrm{prior}})$"
SUMMARY_KEYS = (
    ("return", "mean return per agent"),
    ("coverage", "coverage fraction"),
    ("violation_rate", "violations per agent-step"),
    ("collisions", "collisions"),
    ("kl", "KL(pi_quantum || pi_prior)"),
    ("spike_entropy", "output spike entropy (bits)"),
    ("action_entropy", "action entropy (nats)"),
    (
        "js_diversity",
        "JS divergence of the agents' action histograms (nats; not state-conditioned)",
    ),
    ("state_diversity", "state-conditioned diversity I(agent; action | situation) (nats)"),
    ("mutual_info", "I(O; A) (nats)"),
    ("failovers", "failovers to the prior"),
    ("neuro_failovers", "failovers: the spiking network did not decide"),
    ("quantum_failovers", "failovers: the plan distribution was flat or the backend failed"),
    ("decided_neuro", "share of final actions: the spiking network's own argmax"),
    ("decided_plan", "share of final actions: the plan's suggestion"),
    ("decided_prior", "share of final actions: the prior"),
    ("decided_explore", "share of final actions: exploration"),
    ("decided_shield", "share of final actions: the shield's replacement"),
    ("shield_interventions", "shield interventions"),
    ("tie_rate", "share of spiking decisions tied at the top"),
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
        figs += _training_figures(train, config, out)
    if "after_episode" in evals:
        figs.append(_eval_coverage_figure(evals, out))
    step(1)
    trace_path = run_dir / "trace.npz"
    if trace_path.is_file():
        # savez_compressed: bounded by the members' declared sizes, so no zip bomb inflates.
        raw = read_regular(trace_path, MAX_TRACE_BYTES, "decision trace")
        trace = load_npz_bytes(raw, MAX_TRACE_BYTES, str(trace_path))
        figs += _trace_figures(trace, config, out)
    step(2)
    graph = run_dir / "causal_graph.json"
    if graph.is_file():
        text = read_text_regular(graph, MAX_TRACE_BYTES, "causal graph")
        data = loads_json(text, f"causal graph {graph} (rerun the training)")
        plot_causal_graph(data, out / "causal_graph.png")
        figs.append(("causal_graph.png", "Causal decision graph from counterfactual interventions"))
    step(3)
    return figs


def _training_figures(train: dict[str, np.ndarray], config: Any, out: Path) -> list[Any]:
    """One figure per training curve: KL, violations, spike entropy, return, coverage."""
    ep = train["episode"] + 1
    figs = []
    span = _demonstrations(config)
    if "kl" in train:
        plots.line_plot(
            ep,
            {"train": train["kl"]},
            span=span,
            title=KL_MATH + " per training episode",
            ylabel=r"$D_{\mathrm{KL}}$ (nats)",
            path=out / "kl_divergence.png",
        )
        figs.append(("kl_divergence.png", "KL divergence of the quantum planner from the prior"))
    plots.line_plot(
        ep,
        {"train": train["violation_rate"]},
        span=span,
        title="Safety violations per training episode",
        ylabel="violations per agent-step",
        path=out / "safety_violations.png",
        hline=(config.safety.delta, rf"threshold $\delta = {config.safety.delta}$"),
    )
    figs.append(("safety_violations.png", "Violation rate per episode with the delta line"))
    if "spike_entropy" in train:
        top = math.log2(N_ACTIONS)  # all output neurons equally active, or none active
        plots.line_plot(
            ep,
            {"train": train["spike_entropy"]},
            span=span,
            title="Spike entropy of the output layer per training episode",
            ylabel="entropy (bits)",
            path=out / "spike_entropy.png",
            hline=(
                top,
                rf"maximum $\log_2 {N_ACTIONS} = {top:.2f}$ bits (no preference, or silent)",
            ),
        )
        figs.append(("spike_entropy.png", "Spike entropy of the output layer per episode"))
    figs += _who_decided_figure(ep, train, out, span)
    plots.line_plot(
        ep,
        {"train return": train["return"]},
        span=span,
        title="Mean return per agent per training episode",
        ylabel="mean return per agent",
        path=out / "training_curve.png",
    )
    figs.append(("training_curve.png", "Mean return per agent per training episode"))
    plots.line_plot(
        ep,
        {"train": train["coverage"]},
        span=span,
        title="Coverage per training episode",
        ylabel="coverage fraction",
        path=out / "coverage.png",
    )
    figs.append(("coverage.png", "Coverage fraction per training episode"))
    return figs


def _eval_coverage_figure(evals: dict[str, np.ndarray], out: Path) -> tuple[str, str]:
    """Evaluation coverage: the mean over each evaluation's episodes, with a 95% t-interval."""
    after = evals["after_episode"]
    points = np.unique(after)
    groups = [evals["coverage"][after == a] for a in points]
    mean = np.array([g.mean() for g in groups])
    n = min(len(g) for g in groups)
    bands = None
    if n >= 2:
        half = np.array(
            [stats.t.ppf(0.975, len(g) - 1) * g.std(ddof=1) / math.sqrt(len(g)) for g in groups]
        )
        bands = {f"mean of {n} episodes": (mean - half, mean + half)}
    label = f"mean of {n} episodes" if n >= 2 else "1 episode per evaluation (no CI)"
    plots.line_plot(
        points,
        {label: mean},
        title="Coverage (evaluation without exploration)",
        ylabel="coverage fraction",
        xlabel="after training episode",
        path=out / "eval_coverage.png",
        bands=bands,
    )
    caption = (
        f"Coverage in evaluation without exploration: mean and 95% CI over {n} episodes"
        if n >= 2
        else "Coverage in evaluation without exploration (one episode each: no CI)"
    )
    return ("eval_coverage.png", caption)


def _demonstrations(config: Any) -> tuple[float, float, str] | None:
    """The shaded span of demonstration episodes on the training curves, if the run has any."""
    demos = load_algorithm(config.algo).demonstration_episodes(config)
    return (1, demos, "demonstrations (the prior acts)") if demos > 0 else None


def _who_decided_figure(
    ep: np.ndarray,
    train: dict[str, np.ndarray],
    out: Path,
    span: tuple[float, float, str] | None = None,
) -> list[tuple[str, str]]:
    """Per episode, whose action the hybrid executed (the ``decided_*`` shares)."""
    names = ("neuro", "plan", "prior", "explore", "shield")
    if not all(f"decided_{k}" in train for k in names):
        return []
    labels = {
        "neuro": "spiking network",
        "plan": "plan suggestion",
        "prior": "prior",
        "explore": "exploration",
        "shield": "shield",
    }
    plots.line_plot(
        ep,
        {labels[k]: train[f"decided_{k}"] for k in names},
        span=span,
        title="Who decided the executed action, per training episode",
        ylabel="share of final actions",
        path=out / "who_decided.png",
    )
    return [("who_decided.png", "Share of final actions taken by each source per episode")]


def _trace_figures(trace: dict[str, np.ndarray], config: Any, out: Path) -> list[tuple[str, str]]:
    figs = []
    env = make_env(config)
    env.reset(seed=episode_seed(config.seed, 0, evaluation=True))
    if "positions" in trace:
        plotting.plot_trajectories(trace["positions"], env, out / "trajectories.png")
        figs.append(
            ("trajectories.png", f"Trajectories of all agents over {len(trace['positions'])} steps")
        )
    if "footprint_counts" in trace:
        plotting.plot_coverage_heatmap(trace["footprint_counts"], env, out / "coverage_heatmap.png")
        figs.append(("coverage_heatmap.png", "Sensor-footprint coverage of the evaluation episode"))
    if "raster" in trace:
        raster = trace["raster"]
        counts = trace["spike_counts"][0, 0] if "spike_counts" in trace else None
        plots.spike_raster(
            raster[0, 0],
            config.neuro.dt,
            out / "spike_raster.png",
            "Agent 0, first decision of the evaluation episode",
            out_counts=counts,
            executed=int(trace["actions"][0, 0]) if "actions" in trace else None,
            action_names=ACTIONS,
            q_values=trace["q_values"][0, 0] if "q_values" in trace else None,
        )
        figs.append(("spike_raster.png", "Spike raster of one decision window"))
    env.close()
    return figs


def final_evaluation(evals: dict[str, np.ndarray]) -> tuple[dict[str, float], int, int]:
    """The final evaluation's means: every ``eval.csv`` row after the last evaluated episode.

    The one summary of a run's final evaluation (``report.md`` and what ``qnm-hw run`` prints).

    Returns:
        ``({metric: mean over those episodes}, how many episodes, after which episode)``;
        ``({}, 0, 0)`` without evaluations.
    """
    if "after_episode" not in evals or not len(evals["after_episode"]):
        return {}, 0, 0
    rows = evals["after_episode"] == evals["after_episode"][-1]
    means = {
        k: float(np.mean(v[rows]))
        for k, v in evals.items()
        if k not in ("after_episode", "eval_episode") and np.issubdtype(v.dtype, np.number)
    }
    return means, int(rows.sum()), int(evals["after_episode"][-1])


def _cell(text: str) -> str:
    """A markdown table cell: a ``|`` in the text would end the cell."""
    return text.replace("|", "\\|")


def write_report(run_dir: str | Path, progress: ReportProgress | None = None) -> Path:
    """Regenerate every figure and ``report.md`` of a run directory, under the run's lock.

    A run another process is writing (training, resuming, evaluating) is refused with one
    line (:class:`~qnm_hw.runs.directory.RunLocked`), never reported half-way.
    """
    run_dir = Path(run_dir)
    config = load_run_config(run_dir)
    with RunDirectory(run_dir).locked():
        return _write_report(run_dir, config, progress)


def _write_report(run_dir: Path, config: Any, progress: ReportProgress | None) -> Path:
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
    final, n_final, after = final_evaluation(evals)
    lines[-2] = lines[-2].replace(
        "final evaluation |", f"final evaluation (mean of {n_final} after episode {after}) |"
    )
    for key, label in SUMMARY_KEYS:
        if key not in train and key not in evals:
            continue
        first = train[key][0] if key in train and len(train[key]) else float("nan")
        last = train[key][-1] if key in train and len(train[key]) else float("nan")
        cells = (_cell(label), _fmt(first), _fmt(last), _fmt(final.get(key, float("nan"))))
        lines.append("| " + " | ".join(cells) + " |")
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
        "the final evaluation's first episode), `causal_graph.json`, `checkpoints/` (verified, "
        "atomic).",
        "",
        f"Regenerate with `qnm-hw report --run {run_dir}`.",
        "",
    ]
    return write_bytes_atomic(run_dir / "report.md", "\n".join(lines).encode("utf-8"))
