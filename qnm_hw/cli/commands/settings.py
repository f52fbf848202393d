"""``qnm-hw backends`` and ``qnm-hw show-config``: what a run would use, before it runs."""

from __future__ import annotations

import json
from typing import Annotated, Any

import typer

from qnm_hw.cli.options import (
    AlgoOpt,
    CalibrationOpt,
    ConfigOpt,
    EpisodesOpt,
    NeuroOpt,
    OutOpt,
    PresetOpt,
    QuantumOpt,
    SeedOpt,
    SetOpt,
    resolve_config,
)
from qnm_hw.cli.render import Backends, show
from qnm_hw.core.config import commented_toml
from qnm_hw.core.errors import ConfigError
from qnm_hw.core.registry import availability, list_profiles, load_profile
from qnm_hw.core.secrets import redact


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
    show(Backends(rows))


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
    check_profiles(cfg)
    check_settings(cfg)  # the settings a run refuses, refused here too
    typer.echo(commented_toml(cfg) if comments else cfg.to_toml(), nl=False)


def check_profiles(cfg: Any) -> None:
    """The config's two backend profiles exist and are of their kind (runnable here or not)."""
    for kind, name in (("quantum", cfg.quantum.backend), ("neuromorphic", cfg.neuro.backend)):
        profile = load_profile(name)
        if profile.kind != kind:
            raise ConfigError(
                f"backend {profile.name!r} is a {profile.kind} backend; a {kind} backend is "
                "needed here"
            )
