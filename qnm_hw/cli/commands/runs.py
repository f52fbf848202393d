"""``qnm-hw run``, ``train``, ``evaluate``, ``resume`` and ``report``: one run, start to end."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from qnm_hw.cli.options import (
    AblateOpt,
    AlgoOpt,
    CalibrationOpt,
    ConfigOpt,
    EpisodesOpt,
    EvalEpisodesOpt,
    NeuroOpt,
    OutOpt,
    PresetOpt,
    QuantumOpt,
    ReplaceOpt,
    RunDirOpt,
    SeedOpt,
    SetOpt,
    TensorBoardOpt,
    resolve_config,
)
from qnm_hw.cli.process import on_interrupt, resume_hint
from qnm_hw.cli.progress import PhasedProgress, Reporter
from qnm_hw.cli.render import Evaluation, Line, RunSummary, progress_stats, show

RUN_UNITS = {"training": "episode", "evaluation": "episode", "reporting": "figure group"}


def train_with_progress(
    cfg: Any,
    resume: bool = False,
    replace: bool = False,
    checkpoint: str | None = None,
    report: bool = False,
    restart: bool = False,
) -> Path:
    """Train with labelled progress (training, evaluation, then reporting if ``report``)."""
    from qnm_hw.evaluation.report import write_report
    from qnm_hw.runs.driver import check_start, with_run_dir
    from qnm_hw.runs.driver import train as train_run

    cfg = with_run_dir(cfg)
    on_interrupt(resume_hint(cfg.out))
    check_start(cfg, resume=resume, replace=replace, checkpoint=checkpoint, restart=restart)
    reporter = Reporter()
    reporter.line(f"run folder: {cfg.out}")
    progress = PhasedProgress(reporter, RUN_UNITS, progress_stats)
    try:
        run_dir = train_run(
            cfg,
            resume=resume,
            replace=replace,
            checkpoint=checkpoint,
            restart=restart,
            progress=progress,
            on_start=_start_lines(cfg, reporter, resume),
        )
        if report:
            path = write_report(run_dir, progress)
            progress.close()
            show(Line(f"report: {path}"))
    finally:
        progress.close()
    return run_dir


def _start_lines(cfg: Any, reporter: Reporter, resume: bool) -> Any:
    """The run's ``on_start``: what it resumes, executes on, and the algorithm's notes."""
    from qnm_hw.algorithms.registry import load_algorithm
    from qnm_hw.runs.driver import read_provenance
    from qnm_hw.runs.hardware import changed_records, hardware_line

    def on_start(first: int) -> None:
        # Progress starts once set-up succeeded, so a run that cannot start prints one line.
        total = cfg.train.episodes
        if resume and first >= total:
            reporter.line(
                f"{cfg.out} had already finished ({total}/{total} episodes); "
                "nothing left to train, redoing its final evaluation and report"
            )
        elif resume:
            reporter.line(f"resuming {cfg.out} after episode {first} of {total}")
        # What this session executes on, as provenance.json records it (record, auto, layout).
        sessions = (read_provenance(cfg.out) or {"sessions": [{}]})["sessions"]
        reporter.line(hardware_line(sessions[-1].get("hardware", {})))
        for note in changed_records(sessions):
            reporter.line(f"note: {note}")
        for note in load_algorithm(cfg.algo).notes(cfg) if first < total else []:
            reporter.line(f"note: {note}")

    return on_start


def run_summary(run_dir: Path) -> RunSummary:
    """A trained run's final evaluation, as report.md's final-evaluation column has it."""
    from qnm_hw.evaluation.plots import read_csv
    from qnm_hw.evaluation.report import final_evaluation

    final, n, after = final_evaluation(read_csv(Path(run_dir) / "eval.csv"))
    warning = failover_warning(run_dir, final) if n else None
    return RunSummary(Path(run_dir), final, n, after, warning)


#: Share of the final evaluation's decisions failed over to the prior above which a run says
#: so at its end (a backend failing on every call must not look like a result).
FAILOVER_WARNING_SHARE = 0.5


def failover_warning(run_dir: Path, final: dict[str, float]) -> str | None:
    """One line when most of the final evaluation's decisions failed over to the prior.

    Args:
        run_dir: The run (its config gives the decisions per episode).
        final: The final evaluation's per-episode means (:func:`final_evaluation`).
    """
    from qnm_hw.runs.driver import load_run_config

    if "failovers" not in final:
        return None
    env = load_run_config(run_dir).env
    decisions = env.n_agents * env.max_cycles  # an upper bound: episodes may end earlier
    share = float(final["failovers"]) / decisions
    if share <= FAILOVER_WARNING_SHARE:
        return None
    parts = [
        f"{kind} {final[f'{kind}_{what}']:.4g} {what}"
        for kind in ("quantum", "neuro")
        for what in ("failures", "failovers")
        if f"{kind}_{what}" in final
    ]
    return (
        f"warning: at least {share:.0%} of the final evaluation's decisions failed over to the "
        f"prior (per episode: {', '.join(parts)}); these numbers are mostly the prior's: check "
        "the backends (`qnm-hw backends`) and the run's metrics.csv"
    )


def run(
    preset: PresetOpt = None,
    config: ConfigOpt = None,
    quantum: QuantumOpt = None,
    neuro: NeuroOpt = None,
    algo: AlgoOpt = None,
    seed: SeedOpt = None,
    episodes: EpisodesOpt = None,
    out: OutOpt = None,
    replace: ReplaceOpt = False,
    tensorboard: TensorBoardOpt = False,
    calibration: CalibrationOpt = None,
    ablate: AblateOpt = None,
    set_: SetOpt = None,
) -> None:
    """Train, evaluate and report (the main job; `make demo`)."""
    cfg = resolve_config(
        preset,
        config,
        quantum,
        neuro,
        algo,
        seed,
        episodes,
        out,
        tensorboard,
        calibration,
        ablate,
        set_,
    )
    run_dir = train_with_progress(cfg, replace=replace, report=True)
    show(run_summary(run_dir))


def train(
    preset: PresetOpt = None,
    config: ConfigOpt = None,
    quantum: QuantumOpt = None,
    neuro: NeuroOpt = None,
    algo: AlgoOpt = None,
    seed: SeedOpt = None,
    episodes: EpisodesOpt = None,
    out: OutOpt = None,
    replace: ReplaceOpt = False,
    tensorboard: TensorBoardOpt = False,
    calibration: CalibrationOpt = None,
    ablate: AblateOpt = None,
    set_: SetOpt = None,
) -> None:
    """Train only (no report; `qnm-hw report --run DIR` draws it later)."""
    cfg = resolve_config(
        preset,
        config,
        quantum,
        neuro,
        algo,
        seed,
        episodes,
        out,
        tensorboard,
        calibration,
        ablate,
        set_,
    )
    run_dir = train_with_progress(cfg, replace=replace)
    show(run_summary(run_dir))


def evaluate(
    run_dir: RunDirOpt,
    quantum: QuantumOpt = None,
    neuro: NeuroOpt = None,
    episodes: EvalEpisodesOpt = None,
    seed: SeedOpt = None,
    no_safety: Annotated[
        bool, typer.Option("--no-safety", help="Switch the safety layers off (for comparison).")
    ] = False,
) -> None:
    """Evaluate a trained run, optionally on other backends."""
    from qnm_hw.runs.driver import evaluate_run

    progress = PhasedProgress(Reporter(), RUN_UNITS, progress_stats)
    try:
        rows, path = evaluate_run(
            run_dir,
            quantum=quantum,
            neuro=neuro,
            episodes=episodes,
            seed=seed,
            safety=not no_safety,
            progress=progress,
        )
    finally:
        progress.close()
    show(Evaluation(run_dir, path, rows))


def resume(
    run_dir: RunDirOpt,
    checkpoint: Annotated[
        str | None,
        typer.Option(
            "--checkpoint",
            help="Continue from this checkpoint tag (e.g. ep-000005; see RUN/checkpoints/) "
            "instead of the newest; the newer checkpoints are removed.",
        ),
    ] = None,
    restart: Annotated[
        bool,
        typer.Option(
            "--restart",
            help="Discard the run's checkpoints and train again from episode 0 (when none "
            "of them verifies).",
        ),
    ] = False,
    with_report: Annotated[
        bool,
        typer.Option(
            "--report/--no-report",
            help="Draw the report and its figures when training ends, as `run` does "
            "(--no-report: as `train` does; `qnm-hw report --run RUN` draws it later).",
        ),
    ] = True,
) -> None:
    """Resume a killed or stopped run from its last verified checkpoint."""
    from qnm_hw.runs.driver import load_run_config

    cfg = load_run_config(run_dir).model_copy(update={"out": str(run_dir)})
    train_with_progress(
        cfg, resume=True, checkpoint=checkpoint, report=with_report, restart=restart
    )
    show(run_summary(run_dir))


def report(run_dir: RunDirOpt) -> None:
    """Regenerate plots and report.md from a run directory."""
    from qnm_hw.evaluation.report import write_report

    show(Line(f"report: {write_report(run_dir)}"))
