"""``qnm-hw calibrate``: calibration jobs on one backend, written to its record."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, cast

import typer

from qnm_hw.cli.options import NeuroOpt, QuantumOpt, SetOpt, resolve_config
from qnm_hw.cli.process import on_interrupt
from qnm_hw.cli.progress import PhasedProgress, Reporter
from qnm_hw.cli.render import Calibration, show
from qnm_hw.core.errors import ConfigError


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
    kind = "quantum" if quantum is not None else "neuromorphic"
    name = cast(str, quantum if quantum is not None else neuro)  # exactly one is given
    network, workload = calibration_network(kind, bundle, (preset, config, seed, set_))
    on_interrupt(lambda: "no record was written (an earlier one is intact); run it again")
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
    show(Calibration(done))


def calibration_network(kind: str, bundle: Path | None, run_flags: tuple) -> tuple[Any, Any]:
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
    from qnm_hw.hybrid import PriorRollouts, learner_config, quantum_of
    from qnm_hw.runs.driver import env_spec, make_env

    if cfg is None:
        preset, config, seed, sets = run_flags
        cfg = resolve_config(preset, config, None, None, None, seed, None, None, sets=sets)
    env = make_env(cfg)
    try:
        spec = env_spec(env)
    finally:
        env.close()
    return network, PriorRollouts(learner_config(cfg, spec), quantum_of(cfg).observation)
