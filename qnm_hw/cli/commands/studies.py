"""``qnm-hw evidence``, ``compare`` and ``robustness``: studies over many runs or conditions."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from qnm_hw.cli.options import ConfigOpt, EpisodesOpt, EvalEpisodesOpt, PresetOpt, RunDirOpt
from qnm_hw.cli.process import on_interrupt
from qnm_hw.cli.progress import PhasedProgress, Reporter
from qnm_hw.cli.render import Comparison, Evidence, Robustness, progress_stats, show
from qnm_hw.core.errors import UserError
from qnm_hw.hybrid import ABLATIONS, DECISION_ABLATIONS, check_decision_ablations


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
    show(Evidence(rows, out / "evidence.json"))


def added_rows_note(names: list[str], reference: tuple[str, ...]) -> str | None:
    """The line saying which reference rows compare adds to ``names`` (None: none)."""
    added = [r for r in reference if r not in names]
    if not added:
        return None
    return (
        f"note: compare adds the reference row(s) {', '.join(added)}: every table ranks the "
        "algorithms against them on the same seeds"
    )


def seed_batch_note(rows: list[str], seed_batch: int) -> str | None:
    """The line naming the rows that run one seed per process under ``--seed-batch``."""
    from qnm_hw.evaluation.compare.runner import unbatched_rows

    solo = unbatched_rows(rows) if seed_batch > 1 else []
    if not solo:
        return None
    return (
        f"note: --seed-batch {seed_batch}: {', '.join(solo)} run one seed per process (their "
        "learners take no seed-batched updates); the other rows train their seeds together"
    )


def comparison_progress(reporter: Reporter, *notes: str | None) -> tuple[Any, Any, Any]:
    """``on_plan`` and ``on_result`` callbacks driving one overall bar, and its closer.

    ``notes`` (None: none) are printed once the runs are planned (after every check passed).
    """
    overall: list[Any] = []  # the phase context and the phase, once the runs are planned
    finished = 0

    def planned(tasks: list[Any]) -> None:
        for note in notes:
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


SeedBatchOpt = Annotated[
    int,
    typer.Option(
        "--seed-batch",
        help="Seeds of a row trained together in one process, their learning updates batched "
        "(each run's files as alone; rows that cannot batch run one seed per process). 1: off.",
    ),
]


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
    seed_batch: SeedBatchOpt = 1,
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
    on_interrupt(
        lambda: (
            f"run the same qnm-hw compare with --out {folder} again: finished runs are "
            "reused and partial ones resume from their checkpoints"
        )
    )
    planned, done, close = comparison_progress(
        Reporter(),
        added_rows_note(names, REFERENCE_ROWS),
        seed_batch_note([*names, *REFERENCE_ROWS], seed_batch),
    )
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
            seed_batch=seed_batch,
        )
    finally:
        close()
    show(Comparison(result, seeds, folder, METRICS))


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

    progress = PhasedProgress(Reporter(), {"robustness": "episode"}, progress_stats)
    try:
        result, paths = robustness(
            run_dir, specs, episodes=episodes, out=out, progress=progress, ablate=removed
        )
    finally:
        progress.close()
    show(Robustness(result, paths))
