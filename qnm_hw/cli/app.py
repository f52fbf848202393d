"""The ``qnm-hw`` command line: the typer app, its commands in the order ``--help`` lists them.

The commands live in :mod:`qnm_hw.cli.commands` (one module per group), each result's renderer
in :mod:`qnm_hw.cli.render`, the shared options in :mod:`qnm_hw.cli.options`, and signals,
interrupts and exit codes in :mod:`qnm_hw.cli.process` (exit codes: 0 success, 2 bad input,
3 a port check that ran and failed its thresholds, 1 internal error, 128 + N after signal N).
:func:`main` is the console script.
"""

from __future__ import annotations

from importlib.metadata import version
from typing import Annotated

import typer

from qnm_hw.cli import process
from qnm_hw.cli.commands import bundles, calibrate, runs, settings, studies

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


#: Every command, in the order ``qnm-hw --help`` lists them: (name, function).
COMMANDS = (
    ("backends", settings.backends),
    ("show-config", settings.show_config),
    ("run", runs.run),
    ("train", runs.train),
    ("evaluate", runs.evaluate),
    ("resume", runs.resume),
    ("report", runs.report),
    ("calibrate", calibrate.calibrate),
    ("export", bundles.export),
    ("port", bundles.port),
    ("evidence", studies.evidence),
    ("compare", studies.compare),
    ("robustness", studies.robustness_command),
)
for _name, _command in COMMANDS:
    app.command(_name)(_command)


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point: the app under the process policy (:func:`process.run`)."""
    process.run(app, argv)
