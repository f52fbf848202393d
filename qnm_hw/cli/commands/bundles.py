"""``qnm-hw export`` and ``qnm-hw port``: a trained policy as a bundle, and on other backends."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from qnm_hw.cli.options import NeuroOpt, QuantumOpt, RunDirOpt, SeedOpt
from qnm_hw.cli.process import on_interrupt
from qnm_hw.cli.progress import PhasedProgress, Reporter
from qnm_hw.cli.render import Exported, PortChecks, progress_stats, show
from qnm_hw.core.errors import BackendUnavailable, ConfigError
from qnm_hw.hybrid import PLAN_FEATURE_DIM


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

    on_interrupt(lambda: "no bundle was written; run the export again")
    path = export_bundle(run_dir, out, flavour)
    bundle = load_bundle(path)  # what was written must load back, verified
    show(
        Exported(
            path,
            bundle.spec,
            n_obs=bundle.spec.n_in - PLAN_FEATURE_DIM,
            n_qubits=bundle.template.num_qubits,
            n_angles=bundle.template.num_parameters,
            n_params=len(bundle.planner_state["params"][0]),
            flavour=flavour,
            reader=FLAVOURS[flavour].reader,
        )
    )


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
    finetune_steps: Annotated[
        int | None,
        typer.Option(
            "--finetune-steps",
            help="Weight steps of the fit to other dynamics, at most (default 0: the refractory "
            "choice alone; none measured helped, docs/porting.md).",
        ),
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
    on_interrupt(lambda: "the bundle is untouched and no verdict was written; run it again")
    progress = PhasedProgress(Reporter(), {}, progress_stats)
    try:
        result = port_check(
            bundle,
            quantum,
            neuro,
            episodes=episodes,
            seed=seed,
            out=out,
            thresholds=PortThresholds(min_agreement, max_violation_increase, max_plan_tvd),
            finetune_steps=finetune_steps,
            progress=progress,
        )
    finally:
        progress.close()
    r = result.report
    show(PortChecks(result))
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
