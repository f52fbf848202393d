"""The ``qnm-hw`` command line.

Exit codes: 0 success, 2 bad input (one line on stderr, no traceback), 3 a port check that
ran and failed its thresholds, 1 internal error (set ``QNM_HW_DEBUG=1`` for the traceback).

Each command imports the layer it drives (runs, evaluation, calibration) when it runs, not at
start-up: those pull in torch, Qiskit and Nengo (about 6 s of imports on this machine against
0.5 s for this module), which ``--help``, ``backends`` and a bad-input error should not pay.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import sys
import threading
import traceback
from collections.abc import Callable
from importlib.metadata import version
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from qnm_hw.cli.progress import PhasedProgress, Reporter
from qnm_hw.core.config import (
    commented_toml,
    dotted_overrides,
    load_config,
    merge_tables,
)
from qnm_hw.core.errors import BackendUnavailable, ConfigError, UserError
from qnm_hw.core.registry import availability, list_profiles, load_profile
from qnm_hw.core.secrets import redact
from qnm_hw.hybrid import (
    ABLATIONS,
    DECISION_ABLATIONS,
    PLAN_FEATURE_DIM,
    ablation_overrides,
    check_decision_ablations,
)

if TYPE_CHECKING:  # annotation only: the hardware layer is imported when a command runs
    from qnm_hw.hardware.neuromorphic.spec import NetworkSpec

app = typer.Typer(
    name="qnm-hw",
    help="Quantum and neuromorphic backends for safe, explainable multi-agent RL.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # Click's own help layout: typer's rich panels print a type placeholder after every flag
    # (``--help <bool>``) and cut long flag names at 80 columns; click's wraps them instead.
    rich_markup_mode=None,
    context_settings={"max_content_width": 110},
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"qnm-hw {version('qnm-hw')}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    """Quantum and neuromorphic backends for safe, explainable multi-agent RL."""


# Shared run-config flags: preset < --config < individual flags.
PresetOpt = Annotated[str | None, typer.Option("--preset", help="Preset: demo or paper.")]
ConfigOpt = Annotated[Path | None, typer.Option("--config", help="Run config TOML file.")]
QuantumOpt = Annotated[str | None, typer.Option("--quantum", help="Quantum backend profile.")]
NeuroOpt = Annotated[str | None, typer.Option("--neuro", help="Neuromorphic backend profile.")]
AlgoOpt = Annotated[str | None, typer.Option("--algo", help="Algorithm (hybrid, baselines...).")]
SeedOpt = Annotated[int | None, typer.Option("--seed", help="Master seed.", min=0)]
EpisodesOpt = Annotated[int | None, typer.Option("--episodes", help="Training episodes.", min=1)]
EvalEpisodesOpt = Annotated[
    int | None,
    typer.Option(
        "--episodes", help="Evaluation episodes (default: the run's eval_episodes).", min=1
    ),
]
OutOpt = Annotated[
    Path | None,
    typer.Option(
        "--out",
        help="Run directory (default: runs/ALGO-QUANTUM-NEURO-sSEED-UTCTIME, printed at start).",
    ),
]
RunDirOpt = Annotated[Path, typer.Option("--run", help="Run directory.")]
SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        help="Override one config key, SECTION.KEY=VALUE (TOML value; repeatable), e.g. "
        "--set neuro.lr=0.003 --set env.options.tree_density=0.05.",
    ),
]
CalibrationOpt = Annotated[
    Path | None,
    typer.Option(
        "--calibration",
        help="Calibration record applied to the quantum backend (default: your own record of "
        "its profile from qnm-hw calibrate, else the profile's).",
    ),
]
AblateOpt = Annotated[
    str | None,
    typer.Option(
        "--ablate",
        help=f"Comma-separated hybrid modules to remove: {', '.join(ABLATIONS)} (planner: "
        "the exact classical optimiser's plans; split: the observation split).",
    ),
]


def _overrides(
    quantum: str | None,
    neuro: str | None,
    algo: str | None,
    seed: int | None,
    episodes: int | None,
    out: Path | None,
    tensorboard: bool = False,
    calibration: Path | None = None,
) -> dict[str, Any]:
    data: dict[str, Any] = {}
    if tensorboard:
        data.setdefault("train", {})["tensorboard"] = True
    if quantum is not None:
        data.setdefault("quantum", {})["backend"] = quantum
    if calibration is not None:
        data.setdefault("quantum", {})["calibration"] = str(calibration.expanduser().resolve())
    if neuro is not None:
        data.setdefault("neuro", {})["backend"] = neuro
    if episodes is not None:
        data.setdefault("train", {})["episodes"] = episodes
    if algo is not None:
        data["algo"] = algo
    if seed is not None:
        data["seed"] = seed
    if out is not None:
        data["out"] = str(out)
    return data


def resolve_config(  # noqa: ANN201
    preset,
    config,
    quantum,
    neuro,
    algo,
    seed,
    episodes,
    out,
    tensorboard=False,  # noqa: ANN001
    calibration=None,  # noqa: ANN001
    ablate=None,  # noqa: ANN001
    sets=None,  # noqa: ANN001
):
    """Build the validated run config from the shared flags.

    Order: preset < ``--config`` < ``--set`` pairs < the named flags < ``--ablate``.
    """
    data = merge_tables(
        dotted_overrides(sets or []),
        _overrides(quantum, neuro, algo, seed, episodes, out, tensorboard, calibration),
    )
    names = [a.strip() for a in (ablate or "").split(",") if a.strip()]
    return load_config(preset, config, ablation_overrides(names, onto=data))


def _console() -> Console:
    # soft_wrap: a long path printed off a terminal stays on one line, whole for copying.
    return Console(stderr=False, highlight=False, soft_wrap=True)


def _stats(m: dict[str, float]) -> str:
    if "return" not in m:
        return ""
    return (
        f"return {m['return']:.2f}  coverage {m['coverage']:.3f}  "
        f"violations {m['violation_rate']:.3f}/step"
    )


_RUN_UNITS = {"training": "episode", "evaluation": "episode", "reporting": "figure group"}


def _train_with_progress(
    cfg: Any,
    resume: bool = False,
    replace: bool = False,
    checkpoint: str | None = None,
    report: bool = False,
    restart: bool = False,
) -> Path:
    """Train with labelled progress (training, evaluation, then reporting if ``report``)."""
    from qnm_hw.algorithms.registry import load_algorithm
    from qnm_hw.evaluation.report import write_report
    from qnm_hw.runs.driver import check_start, read_provenance, with_run_dir
    from qnm_hw.runs.driver import train as train_run
    from qnm_hw.runs.hardware import changed_records, hardware_line

    cfg = with_run_dir(cfg)
    _on_interrupt(_resume_hint(cfg.out))
    check_start(cfg, resume=resume, replace=replace, checkpoint=checkpoint, restart=restart)
    reporter = Reporter()
    reporter.line(f"run folder: {cfg.out}")
    progress = PhasedProgress(reporter, _RUN_UNITS, _stats)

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

    try:
        run_dir = train_run(
            cfg,
            resume=resume,
            replace=replace,
            checkpoint=checkpoint,
            restart=restart,
            progress=progress,
            on_start=on_start,
        )
        if report:
            path = write_report(run_dir, progress)
            progress.close()
            _console().print(f"report: {path}")
    finally:
        progress.close()
    return run_dir


def _print_summary(run_dir: Path) -> None:
    from qnm_hw.evaluation.plots import read_csv
    from qnm_hw.evaluation.report import final_evaluation

    final, n, after = final_evaluation(read_csv(Path(run_dir) / "eval.csv"))
    if not n:
        return
    # The same means as report.md's final-evaluation column (one summary, one function).
    episodes = f"{n} episode{'s' if n > 1 else ''}"
    table = Table(title=f"final evaluation, mean of {episodes} after training episode {after}")
    table.add_column("metric")
    table.add_column("value")
    for key in (
        "return",
        "coverage",
        "violation_rate",
        "collisions",
        "kl",
        "spike_entropy",
        "state_diversity",
        "mutual_info",
        "failovers",
    ):
        if key in final:
            table.add_row(key, f"{final[key]:.4g}")
    _console().print(table)
    warning = _failover_warning(run_dir, final)
    if warning:
        _console().print(warning)
    _console().print(f"run folder: {run_dir}")


#: Share of the final evaluation's decisions failed over to the prior above which a run says
#: so at its end (a backend failing on every call must not look like a result).
FAILOVER_WARNING_SHARE = 0.5


def _failover_warning(run_dir: Path, final: dict[str, float]) -> str | None:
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


@app.command()
def backends(
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
) -> None:
    """List every backend profile: name, kind, whether it can run here and, if not, why."""
    rows = []
    for profile in list_profiles():
        avail = availability(profile)
        rows.append(
            {
                "name": profile.name,
                "kind": profile.kind,
                "implementation": profile.implementation,
                "available": avail.ok,
                "reason": redact(avail.reason),
                "description": profile.description,
                "source": profile.source,
            }
        )
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    table = Table(title="qnm-hw backends")
    for col in ("name", "kind", "runs here", "profile file", "notes"):
        table.add_column(col)
    for row in rows:
        ok = "[green]yes[/green]" if row["available"] else "[red]no[/red]"
        file = _profile_file(row["source"])
        table.add_row(row["name"], row["kind"], ok, file, row["reason"] or row["description"])
    Console(width=max(140, Console().width)).print(table)


def _profile_file(source: str) -> str:
    """Where a profile was read from: ``shipped/NAME.toml``, or a path (relative when under .)."""
    from importlib import resources

    path = Path(source)
    shipped = Path(str(resources.files("qnm_hw") / "profiles"))
    if path.parent == shipped:
        return f"shipped/{path.name}"
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


@app.command("show-config")
def show_config(
    preset: PresetOpt = None,
    config: ConfigOpt = None,
    quantum: QuantumOpt = None,
    neuro: NeuroOpt = None,
    algo: AlgoOpt = None,
    seed: SeedOpt = None,
    episodes: EpisodesOpt = None,
    out: OutOpt = None,
    calibration: CalibrationOpt = None,
    set_: SetOpt = None,
    comments: Annotated[
        bool, typer.Option("--comments", help="Each key's description as a comment above it.")
    ] = False,
) -> None:
    """Print the resolved, validated run config as TOML."""
    from qnm_hw.runs.driver import check_settings

    cfg = resolve_config(
        preset,
        config,
        quantum,
        neuro,
        algo,
        seed,
        episodes,
        out,
        calibration=calibration,
        sets=set_,
    )
    _check_profiles(cfg)
    check_settings(cfg)  # the settings a run refuses, refused here too
    typer.echo(commented_toml(cfg) if comments else cfg.to_toml(), nl=False)


def _check_profiles(cfg: Any) -> None:
    """The config's two backend profiles exist and are of their kind (runnable here or not)."""
    for kind, name in (("quantum", cfg.quantum.backend), ("neuromorphic", cfg.neuro.backend)):
        profile = load_profile(name)
        if profile.kind != kind:
            raise ConfigError(
                f"backend {profile.name!r} is a {profile.kind} backend; a {kind} backend is "
                "needed here"
            )


TensorBoardOpt = Annotated[
    bool,
    typer.Option(
        "--tensorboard",
        help="Also write the metrics as TensorBoard scalars in RUN/tensorboard/ "
        "(extra: pip install 'qnm-hw[tensorboard]').",
    ),
]
ReplaceOpt = Annotated[
    bool,
    typer.Option(
        "--replace",
        help="Start afresh in --out: remove the previous run's own files (config, metrics, "
        "checkpoints, trace, figures, report); keep everything else there.",
    ),
]


@app.command()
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
    run_dir = _train_with_progress(cfg, replace=replace, report=True)
    _print_summary(run_dir)


@app.command()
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
    run_dir = _train_with_progress(cfg, replace=replace)
    _print_summary(run_dir)


@app.command()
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

    progress = PhasedProgress(Reporter(), _RUN_UNITS, _stats)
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
    table = Table(title=f"evaluation of {run_dir} ({path.name})")
    keys = ("eval_episode", "return", "coverage", "violation_rate", "collisions", "failovers")
    for key in keys:
        table.add_column(key)
    for row in rows:
        table.add_row(*(f"{row.get(k, float('nan')):.4g}" for k in keys))
    _console().print(table)


@app.command()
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
) -> None:
    """Resume a killed or stopped run from its last verified checkpoint."""
    from qnm_hw.runs.driver import load_run_config

    cfg = load_run_config(run_dir).model_copy(update={"out": str(run_dir)})
    _train_with_progress(cfg, resume=True, checkpoint=checkpoint, report=True, restart=restart)
    _print_summary(run_dir)


@app.command()
def report(run_dir: RunDirOpt) -> None:
    """Regenerate plots and report.md from a run directory."""
    from qnm_hw.evaluation.report import write_report

    _console().print(f"report: {write_report(run_dir)}")


@app.command()
def calibrate(
    quantum: QuantumOpt = None,
    neuro: NeuroOpt = None,
    job: Annotated[str, typer.Option("--job", help="Calibration job name, or all.")] = "all",
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Record file (default: $XDG_DATA_HOME/qnm-hw/calibration/NAME.json, the record "
            "the next runs on NAME use).",
        ),
    ] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace a stale record.")] = False,
    bundle: Annotated[
        Path | None,
        typer.Option("--bundle", help="Neuro jobs: calibrate for this bundle's network."),
    ] = None,
    preset: Annotated[
        str | None,
        typer.Option("--preset", help="Neuro jobs: the run preset whose network to calibrate for."),
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option("--config", help="Neuro jobs: the run config whose network to calibrate for."),
    ] = None,
    seed: Annotated[
        int | None, typer.Option("--seed", help="Neuro jobs: that run's master seed.", min=0)
    ] = None,
    set_: SetOpt = None,
) -> None:
    """Run calibration jobs on a backend and write a record.

    Quantum jobs: readout, gates, mitigation. Neuromorphic jobs: quantization, timing, for the
    network of --bundle, else for the untrained network a run of --preset/--config/--seed
    (default: the demo preset) starts from. The record goes to --out, else to the user data
    folder (never into the package), where the next run on that backend finds it; apply
    another to a run with --calibration FILE.
    """
    from qnm_hw.calibration import run_calibration

    if (quantum is None) == (neuro is None):
        raise ConfigError("give exactly one of --quantum NAME or --neuro NAME")
    kind, name = ("quantum", quantum) if quantum is not None else ("neuromorphic", neuro)
    network, workload = _calibration_network(kind, bundle, (preset, config, seed, set_))
    _on_interrupt(lambda: "no record was written (an earlier one is intact); run it again")
    reporter = Reporter()
    progress = PhasedProgress(
        reporter, {}, lambda m: f"next: {m['job']}" if m.get("job") else "all done"
    )
    try:
        done = run_calibration(
            name,
            kind,
            job,
            out,
            force=force,
            network=network,
            workload=workload,
            progress=progress,
        )
    finally:
        progress.close()
    _print_calibration(done)


def _print_calibration(done: Any) -> None:
    """Each job's own summary (and table), and the jobs the record kept from before."""
    table = Table(title=f"calibration record {done.path}")
    table.add_column("job")
    table.add_column("result")
    for job, result in done.ran:
        table.add_row(job.name, job.summary(result))
    ran = {job.name for job, _ in done.ran}
    for name, entry in done.record.jobs.entries().items():
        if name not in ran:
            table.add_row(name, f"kept from {entry.created}")
    _console().print(table)
    for job, result in done.ran:
        extra = job.table(result)
        if extra is not None:
            _console().print(_job_table(extra))
    if done.next_runs_use_it:
        _console().print(
            f"the next runs on {done.record.backend} use this record (unless given "
            "--calibration FILE)"
        )
    elif done.record.kind == "quantum":
        _console().print(f"apply it to a run with --calibration {done.path}")


def _job_table(spec: Any) -> Table:
    """A job's :class:`~qnm_hw.calibration.base.JobTable` as a rich table."""
    table = Table(title=spec.title)
    for i, col in enumerate(spec.columns):
        numeric = i < len(spec.columns) - 1
        table.add_column(col, justify="right" if numeric else "left", no_wrap=True)
    for r, row in enumerate(spec.rows):
        cells = [f"[bold]{c}[/bold]" if (r, k) in spec.bold else c for k, c in enumerate(row)]
        table.add_row(*cells)
    return table


def _calibration_network(kind: str, bundle: Path | None, run_flags: tuple) -> tuple[Any, Any]:
    """The neuromorphic jobs' network: the bundle's, or the run config's untrained one.

    Returns ``(network, workload)``: the bundle's :class:`NetworkSpec` (or None) and the
    default :class:`~qnm_hw.hybrid.workload.PriorRollouts` (the recorded inputs, and without a
    bundle the network) over the hybrid's learner settings for the run config ``run_flags`` =
    ``(preset, config, seed, sets)`` names; ``(None, None)`` for quantum jobs.
    """
    given = [
        f
        for f, v in zip(("--preset", "--config", "--seed", "--set"), run_flags, strict=True)
        if v not in (None, [], ())
    ]
    if kind != "neuromorphic":
        if bundle is not None or given:
            flags = ", ".join((["--bundle"] if bundle is not None else []) + given)
            raise ConfigError(f"{flags} choose the network for neuromorphic jobs; drop them here")
        return None, None
    network = cfg = None
    if bundle is not None:  # its network; the workload still records the inputs (its fields)
        if given:
            raise ConfigError(f"--bundle gives the network; drop {', '.join(given)}")
        from qnm_hw.evaluation.bundle import load_bundle

        loaded = load_bundle(bundle)
        network, cfg = loaded.spec, loaded.config
    from qnm_hw.hybrid import PriorRollouts, learner_config
    from qnm_hw.runs.driver import env_spec, make_env

    if cfg is None:
        preset, config, seed, sets = run_flags
        cfg = resolve_config(preset, config, None, None, None, seed, None, None, sets=sets)
    env = make_env(cfg)
    try:
        spec = env_spec(env)
    finally:
        env.close()
    return network, PriorRollouts(learner_config(cfg, spec), cfg.quantum.observation)


@app.command()
def export(
    run_dir: RunDirOpt,
    out: Annotated[Path, typer.Option("--out", help="Bundle directory to write.")],
    flavour: Annotated[
        str,
        typer.Option(
            "--flavour",
            help="NIR flavour of network.nir: standard (default), neurons, or the reader it is "
            "for: norse, snntorch, rockpool, sinabs (networks trained with --neuro "
            "nir-portable / nir-portable-zero).",
        ),
    ] = "standard",
) -> None:
    """Export a trained policy as a portable bundle (NIR + QPY/OpenQASM 3 + manifest)."""
    from qnm_hw.evaluation.bundle import export_bundle, load_bundle
    from qnm_hw.hardware.neuromorphic.nir_flavours import FLAVOURS

    _on_interrupt(lambda: "no bundle was written; run the export again")
    path = export_bundle(run_dir, out, flavour)
    bundle = load_bundle(path)  # what was written must load back, verified
    spec, template = bundle.spec, bundle.template
    n_params = len(bundle.planner_state["params"][0])
    n_obs = spec.n_in - PLAN_FEATURE_DIM
    _console().print(
        f"bundle: {path}\n"
        f"  network {spec.n_in}-{spec.n_hidden}-{spec.n_out}: {spec.n_in} inputs = {n_obs} "
        f"observation values + {PLAN_FEATURE_DIM} features of the chosen plan, "
        f"{spec.n_hidden} hidden LIF neurons, {spec.n_out} output LIF neurons "
        f"({_readout_groups(spec)})\n"
        f"  planner {template.num_qubits} qubits x {template.num_parameters} gate angles: "
        f"one angle per gate, set from the observation and {n_params} trainable parameters "
        "(angles = J(o) theta)\n"
        f"  network.nir: NIR flavour {flavour}, for {FLAVOURS[flavour].reader}"
    )


def _readout_groups(spec: NetworkSpec) -> str:
    """How the output neurons read out: '9 actions x 8 + a value group of 8'."""
    groups = f"{spec.n_actions} actions x {spec.population}"
    return groups + (f" + a value group of {spec.population}" if spec.value_group else "")


@app.command()
def port(
    bundle: Annotated[Path, typer.Option("--bundle", help="Policy bundle directory.")],
    quantum: QuantumOpt = None,
    neuro: NeuroOpt = None,
    episodes: Annotated[
        int | None, typer.Option("--episodes", help="Evaluation episodes (default 3).", min=1)
    ] = None,
    seed: SeedOpt = None,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out", help="Report folder (default: ports/BUNDLE/QUANTUM+NEURO; never the bundle)."
        ),
    ] = None,
    min_agreement: Annotated[
        float, typer.Option("--min-agreement", help="Least action agreement to pass.", min=0, max=1)
    ] = 0.9,
    max_violation_increase: Annotated[
        float | None,
        typer.Option("--max-violation-increase", help="Default: the policy's safety delta.", min=0),
    ] = None,
    max_plan_tvd: Annotated[
        float | None, typer.Option("--max-plan-tvd", help="Enforce a plan TVD limit.", min=0, max=1)
    ] = None,
) -> None:
    """Port a bundle onto target backends and check it still behaves the same.

    A half not named stays on the backend the bundle was trained on.
    Exit codes: 0 verdict pass; 3 verdict fail (the report says which check); 2 bad input, or
    verdict incomplete because a target cannot run here (e.g. loihi without Intel NxSDK) -- the
    report is still written with everything else measured.
    """
    from qnm_hw.evaluation.bundle import load_bundle
    from qnm_hw.evaluation.port import PortThresholds, port_check, remedy

    if quantum is None and neuro is None:
        raise ConfigError("port needs a target: --quantum TARGET and/or --neuro TARGET")
    if quantum is None or neuro is None:  # the unchanged half: the bundle's own backend
        trained = load_bundle(bundle).config
        quantum = quantum or trained.quantum.backend
        neuro = neuro or trained.neuro.backend
    _on_interrupt(lambda: "the bundle is untouched and no verdict was written; run it again")
    progress = PhasedProgress(Reporter(), {}, _stats)
    try:
        result = port_check(
            bundle,
            quantum,
            neuro,
            episodes=episodes,
            seed=seed,
            out=out,
            thresholds=PortThresholds(min_agreement, max_violation_increase, max_plan_tvd),
            progress=progress,
        )
    finally:
        progress.close()
    r = result.report
    _print_port_checks(result)
    if result.verdict == "incomplete":
        raise BackendUnavailable(
            f"{'; '.join(result.unavailable)} (port verdict incomplete; the rest of the report "
            f"is in {result.json_path.parent})"
        )
    if result.verdict == "fail":
        from qnm_hw.evaluation.port import PortCheckFailed

        failed = [k for k, c in r["checks"].items() if c["ok"] is False]
        raise PortCheckFailed(
            f"port verdict fail ({', '.join(failed)} outside threshold); to try: "
            f"{remedy(failed[0], quantum, neuro, bundle)}; report: {result.markdown_path}"
        )


def _print_port_checks(result: Any) -> None:
    """The port's checks as a table, then its verdict line."""
    r = result.report
    table = Table(title=f"port check {r['target']['quantum']} + {r['target']['neuro']}")
    for column in ("check", "value", "threshold", "ok"):
        table.add_column(column)
    for name, c in r["checks"].items():
        value = "n/a" if c["value"] is None else f"{c['value']:.4g}"
        ok = "n/a" if c["ok"] is None else ("yes" if c["ok"] else "no")
        table.add_row(name, value, f"{c['threshold']:.4g}", ok)
    _console().print(table)
    _console().print(f"verdict: {result.verdict}; report: {result.markdown_path}")


@app.command()
def evidence(
    seeds: Annotated[int, typer.Option("--seeds", min=1, help="Seeds: one trained run each.")] = 3,
    preset: PresetOpt = None,
    out: Annotated[
        Path, typer.Option("--out", help="Folder for the runs and evidence.json.")
    ] = Path("runs/evidence"),
    eval_episodes: Annotated[
        int,
        typer.Option("--eval-episodes", min=1, help="Evaluation episodes of every policy."),
    ] = 10,
) -> None:
    """Evidence of learning: trained vs untrained, random and safety-off, same eval episodes."""
    from qnm_hw.evaluation.evidence import evidence as run_evidence

    rows = run_evidence(out, seeds, preset or "demo", eval_episodes=eval_episodes)
    table = Table(title=f"evidence of learning ({out / 'evidence.json'})")
    for key in rows[0]:
        table.add_column(key)
    for r in rows:
        table.add_row(*(f"{v:.3f}" if isinstance(v, float) else str(v) for v in r.values()))
    _console().print(table)


def _added_rows_note(names: list[str], reference: tuple[str, ...]) -> str | None:
    """The line saying which reference rows compare adds to ``names`` (None: none)."""
    added = [r for r in reference if r not in names]
    if not added:
        return None
    return (
        f"note: compare adds the reference row(s) {', '.join(added)}: every table ranks the "
        "algorithms against them on the same seeds"
    )


def _comparison_progress(reporter: Reporter, note: str | None) -> tuple[Any, Any, Any]:
    """``on_plan`` and ``on_result`` callbacks driving one overall bar, and its closer.

    ``note`` is printed once the runs are planned (after every check passed).
    """
    overall: list[Any] = []  # the phase context and the phase, once the runs are planned
    finished = 0

    def planned(tasks: list[Any]) -> None:
        if note is not None:
            reporter.line(note)
        cm = reporter.phase("comparison", len(tasks), "run")
        overall.extend((cm, cm.__enter__()))

    def done(o: Any) -> None:
        nonlocal finished
        finished += 1
        if o.error is not None:
            reporter.line(f"failed {o.task.algo} seed {o.task.seed}: {o.error}")
            stats = f"last: {o.task.algo} seed {o.task.seed} failed"
        else:
            r = o.result
            stats = f"last: {r['algo']} seed {r['seed']} {r['status']} ({r['wall_s']:.1f} s)"
        overall[1].update(finished, stats)

    def close() -> None:
        if overall:
            overall[0].__exit__(None, None, None)

    return planned, done, close


def _print_comparison(result: dict[str, Any], seeds: int, folder: Path, metrics: Any) -> None:
    """The IQM table of every algorithm and metric (the CIs are in compare.md)."""
    table = Table(title=f"IQM over {seeds} seeds (95% CIs in {folder / 'compare.md'})")
    table.add_column("algorithm")
    for m in metrics:
        table.add_column(m.key)
    for algo in result["algos"]:
        cells = []
        for m in metrics:
            s = result["summaries"][m.key][algo]
            cells.append("n/a" if s is None else f"{s['iqm']:.4g}")
        table.add_row(algo, *cells)
    Console(width=max(140, Console().width)).print(table)


FirstSeedOpt = Annotated[
    int, typer.Option("--first-seed", help="First master seed (FIRST .. FIRST+SEEDS-1).", min=0)
]


AlgosOpt = Annotated[
    str, typer.Option("--algos", help="Comma-separated algorithms (random and prior are added).")
]
ExecutorOpt = Annotated[str, typer.Option("--executor", help="local, ray or sequential.")]
CompareEvalOpt = Annotated[
    int,
    typer.Option(
        "--eval-episodes", help="Protocol evaluation episodes per run and world set.", min=1
    ),
]
RayAddressOpt = Annotated[
    str | None,
    typer.Option("--ray-address", help="Existing Ray cluster HOST:PORT (--executor ray)."),
]
CompareAblateOpt = Annotated[
    str | None,
    typer.Option(
        "--ablate",
        help="Comma-separated ablations; each adds the row hybrid~NAME "
        f"({', '.join(ABLATIONS)}). Rows may also be named in --algos.",
    ),
]


@app.command()
def compare(
    algos: AlgosOpt = "hybrid,qmix,vdn,vdn-snn,mappo,maddpg",
    seeds: Annotated[int, typer.Option("--seeds", help="Seeds per algorithm.", min=1)] = 10,
    first_seed: FirstSeedOpt = 0,
    preset: PresetOpt = None,
    episodes: EpisodesOpt = None,
    executor: ExecutorOpt = "local",
    out: Annotated[
        Path | None, typer.Option("--out", help="Comparison folder (default: runs/compare).")
    ] = None,
    jobs: Annotated[
        int | None, typer.Option("--jobs", help="Parallel runs (default: cores).", min=1)
    ] = None,
    config: ConfigOpt = None,
    eval_episodes: CompareEvalOpt = 10,
    ray_address: RayAddressOpt = None,
    ablate: CompareAblateOpt = None,
    robustness: Annotated[
        list[str] | None,
        typer.Option(
            "--robustness",
            help="Also evaluate every run under this --perturb SPEC (repeatable; qnm-hw "
            "robustness --help) and report the robustness family beside the nominal one.",
        ),
    ] = None,
) -> None:
    """Run every (algorithm, seed) and compare with paired Wilcoxon tests.

    Resumable: rerun the same command after a stop; finished runs are reused, interrupted ones
    resume from their checkpoints.
    """
    from qnm_hw.evaluation.compare.executors import EXECUTORS
    from qnm_hw.evaluation.compare.runner import (
        METRICS,
        REFERENCE_ROWS,
        parse_algos,
        run_comparison,
    )

    names = parse_algos(algos, ablate)
    if executor not in EXECUTORS:
        raise UserError(f"unknown executor {executor!r}; choose local or ray (or sequential)")
    folder = out if out is not None else Path("runs/compare")
    console = _console()
    _on_interrupt(
        lambda: (
            f"run the same qnm-hw compare with --out {folder} again: finished runs are "
            "reused and partial ones resume from their checkpoints"
        )
    )
    planned, done, close = _comparison_progress(Reporter(), _added_rows_note(names, REFERENCE_ROWS))
    try:
        result = run_comparison(
            names,
            seeds,
            folder,
            preset=preset or (None if config is not None else "demo"),
            episodes=episodes,
            executor=executor,
            jobs=jobs,
            on_result=done,
            on_plan=planned,
            config_file=config,
            eval_episodes=eval_episodes,
            ray_address=ray_address,
            first_seed=first_seed,
            robustness=tuple(robustness or ()),
        )
    finally:
        close()
    _print_comparison(result, seeds, folder, METRICS)
    console.print(f"summary: {folder / 'compare.md'}  figure: {folder / 'compare.png'}")


# -- robustness (issue 34): Robust Return and Policy Deviation under perturbations -------------
PerturbOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--perturb",
        help="A perturbation sweep, KIND:S1[,S2...][:KEY=VALUE...] (repeatable; '+' composes "
        "kinds), e.g. obs-noise:0.05,0.2 or adversarial:0.05:steps=1. Kinds: obs-noise, "
        "obs-dropout, obs-stale, adversarial, actuator-noise, wind, fast-obstacles, "
        "quantum-noise, readout-drift, quantum-outage, weight-noise, neuron-dropout, "
        "timing-jitter (docs/robustness.md). Default: every kind at two strengths.",
    ),
]
RobustOutOpt = Annotated[
    Path | None,
    typer.Option("--out", help="Folder for robustness.json/.md/.png (default: RUN/robustness)."),
]
RobustAblateOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--ablate",
        help="Evaluate the hybrid's checkpoint without a decision-time layer (repeatable): "
        f"{', '.join(DECISION_ABLATIONS)}. The same weights, nominal included, e.g. graceful "
        "degradation with and without fusion and failover.",
    ),
]


def _robustness_table(result: dict[str, Any]) -> Table:
    """Every condition's mean return, drop, violation rate and Policy Deviation (or reason)."""
    table = Table(title=f"robustness of {result['algo']} ({result['episodes']} episodes each)")
    for col in ("condition", "return", "drop", "violation rate", "deviation"):
        table.add_column(col)
    nom = result["nominal"]["summary"]

    def num(s: dict[str, Any] | None) -> str:
        return "n/a" if s is None or s.get("mean") is None else f"{s['mean']:.4g}"

    table.add_row("nominal", num(nom["return"]), "", num(nom["violation_rate"]), "")
    for sw in result["sweeps"]:
        for c in sw["conditions"]:
            if c["status"] != "ok":
                table.add_row(c["label"], f"{c['status']}: {c['reason']}", "", "", "")
                continue
            m = c["summary"]
            cells = (m["return"], m["return_drop"], m["violation_rate"], m["policy_deviation"])
            table.add_row(c["label"], *(num(x) for x in cells))
    return table


@app.command("robustness")
def robustness_command(
    run_dir: RunDirOpt,
    perturb: PerturbOpt = None,
    episodes: EvalEpisodesOpt = None,
    out: RobustOutOpt = None,
    ablate: RobustAblateOpt = None,
) -> None:
    """Robust Return and Policy Deviation of a trained run under perturbations.

    Each condition runs the run's newest checkpoint on the same evaluation episodes as the
    nominal evaluation (paired), with 95% paired bootstrap intervals.
    """
    from qnm_hw.evaluation.robustness import DEFAULT_SPECS, parse_spec

    specs = list(perturb) if perturb else list(DEFAULT_SPECS)
    for spec in specs:  # every SPEC refused before anything is evaluated (or imported)
        parse_spec(spec)
    removed = check_decision_ablations(tuple(ablate or ()))
    from qnm_hw.evaluation.robustness.runner import robustness

    progress = PhasedProgress(Reporter(), {"robustness": "episode"}, _stats)
    try:
        result, paths = robustness(
            run_dir, specs, episodes=episodes, out=out, progress=progress, ablate=removed
        )
    finally:
        progress.close()
    Console(width=max(140, Console().width)).print(_robustness_table(result))
    _console().print(f"summary: {paths['md']}  figure: {paths['png']}  numbers: {paths['json']}")


# -- interrupts and the user's environment ----------------------------------------------------
#: Exit code of a run stopped by each signal: 128 + the signal number, the shell's convention
#: (what a shell reports for a process the signal killed), so a supervisor that sent SIGTERM
#: sees 143 and a Ctrl-C 130, whichever way the process ended.
_SIGNALS = {signal.SIGINT: "SIGINT", signal.SIGTERM: "SIGTERM", signal.SIGHUP: "SIGHUP"}
_received: list[int] = []


def _nothing_half_written() -> str:
    return "nothing was left half-written; run the command again"


#: What the interrupted command tells the user to do next (set by the long commands).
_interrupt_hint: Callable[[], str] = _nothing_half_written


def _on_interrupt(hint: Callable[[], str]) -> None:
    global _interrupt_hint
    _interrupt_hint = hint


def _resume_hint(run_dir: str | Path) -> Callable[[], str]:
    def hint() -> str:
        if (Path(run_dir) / "config.toml").is_file():
            return f"resume with qnm-hw resume --run {run_dir}"
        return "no run was started; run the command again"

    return hint


def _raise_interrupt(signum: int, frame: Any) -> None:  # noqa: ARG001
    # SIGTERM and SIGHUP end the command the way Ctrl-C does: the stack unwinds through every
    # ``finally`` (locks released, temp files removed), so the last checkpoint stays valid.
    _received.append(signum)
    raise KeyboardInterrupt


def _install_signal_handlers() -> None:
    if threading.current_thread() is not threading.main_thread():
        return  # signals are delivered to the main thread only (e.g. main() called in a test)
    for signum in _SIGNALS:
        signal.signal(signum, _raise_interrupt)


def _exit_interrupted() -> None:
    signum = _received[0] if _received else signal.SIGINT
    # Further signals while the message is printed must not print a traceback instead.
    for s in _SIGNALS:
        signal.signal(s, signal.SIG_IGN)
    print(f"qnm-hw: interrupted ({_SIGNALS[signum]}); {_interrupt_hint()}", file=sys.stderr)
    sys.exit(128 + signum)


#: OS errors that are the user's environment, with what to do about each.
_ENVIRONMENT_ERRNOS = {
    errno.ENOSPC: "free space there or choose another folder",
    errno.EDQUOT: "the disk quota is used up: free space or choose another folder",
    errno.EROFS: "that file system is read-only: choose a writable folder",
    errno.EACCES: "permission denied: choose a folder you can write or fix its permissions",
    errno.EPERM: "operation not permitted there: choose another folder",
    errno.ENAMETOOLONG: "shorten the path",
    errno.ENOTDIR: "a part of that path is a file, not a folder: choose another path",
    errno.EISDIR: "that path is a folder: give a file",
    errno.EEXIST: "that path exists (perhaps as a file): choose another path",
    errno.ELOOP: "too many symbolic links in that path",
    errno.ENOENT: "a folder on that path does not exist (or was removed): check the path",
    errno.EMFILE: "too many open files: raise the limit (ulimit -n)",
    errno.ENFILE: "too many open files on this system",
    errno.EIO: "the device reported an I/O error",
    errno.ETXTBSY: "that file is busy",
}


def _environment_error(err: BaseException) -> OSError | None:
    """The OSError of the user's environment behind ``err`` (itself or its cause), if any."""
    while err is not None:
        if isinstance(err, OSError) and err.errno in _ENVIRONMENT_ERRNOS:
            return err
        err = err.__cause__
    return None


def _exit_environment_error(err: OSError) -> None:
    where = err.filename if err.filename is not None else "(path not known)"
    if err.filename2 is not None:
        where = f"{where} -> {err.filename2}"
    name = errno.errorcode.get(err.errno, str(err.errno))
    hint = _ENVIRONMENT_ERRNOS[err.errno]
    print(
        f"qnm-hw: error: {os.strerror(err.errno)} ({name}): {redact(str(where))}; {hint} "
        "(files written before are intact)",
        file=sys.stderr,
    )
    sys.exit(2)


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point: maps errors to exit codes and one-line messages."""
    _install_signal_handlers()
    try:
        # standalone_mode=False: typer returns a command's exit code (130 after Ctrl-C)
        # instead of exiting, and raises the errors mapped below.
        code = app(args=argv, prog_name="qnm-hw", standalone_mode=False)
    except UserError as err:
        print(f"qnm-hw: error: {redact(str(err))}", file=sys.stderr)
        sys.exit(err.exit_code)
    except typer.Exit as err:
        sys.exit(err.exit_code)
    except typer.TyperException as err:
        # Bare `qnm-hw`: the "error" is the help text. Typer vendors click privately, so its
        # NoArgsIsHelpError is known by name only (typer's own rich_utils checks it this way).
        if err.__class__.__name__ == "NoArgsIsHelpError" or not err.format_message():
            print(err.format_message())
            sys.exit(0)
        # Usage errors (unknown flag, bad value): the parser's own message, exit 2.
        print(f"qnm-hw: error: {redact(err.format_message())}", file=sys.stderr)
        sys.exit(err.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        _exit_interrupted()
    except Exception as err:
        env_err = _environment_error(err)
        if env_err is not None:
            _exit_environment_error(env_err)
        # A bug: say so, keep the traceback behind a switch.
        if os.environ.get("QNM_HW_DEBUG"):
            print(redact(traceback.format_exc()), file=sys.stderr)
        print(
            f"qnm-hw: internal error: {err.__class__.__name__}: {redact(str(err))} "
            "(set QNM_HW_DEBUG=1 for the traceback; please report it)",
            file=sys.stderr,
        )
        sys.exit(1)
    if _received or code == 130:
        _exit_interrupted()
    sys.exit(code if isinstance(code, int) else 0)
