"""The command line's shared option types, and the run config they resolve to.

Each option is a typed ``Annotated`` alias, one definition per flag that several commands take
(an option only one command takes sits beside it, in :mod:`qnm_hw.cli.commands`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from qnm_hw.core.config import RunConfig, dotted_overrides, load_config, merge_tables
from qnm_hw.hybrid import ABLATIONS, ablation_overrides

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


def resolve_config(
    preset: str | None,
    config: Path | None,
    quantum: str | None,
    neuro: str | None,
    algo: str | None,
    seed: int | None,
    episodes: int | None,
    out: Path | None,
    tensorboard: bool = False,
    calibration: Path | None = None,
    ablate: str | None = None,
    sets: list[str] | None = None,
) -> RunConfig:
    """Build the validated run config from the shared flags.

    Order: preset < ``--config`` < ``--set`` pairs < the named flags < ``--ablate``.
    """
    data = merge_tables(
        dotted_overrides(sets or []),
        _overrides(quantum, neuro, algo, seed, episodes, out, tensorboard, calibration),
    )
    names = [a.strip() for a in (ablate or "").split(",") if a.strip()]
    return load_config(preset, config, ablation_overrides(names, onto=data))
