"""The ``qnm-hw`` command line (typer); the commands live in :mod:`qnm_hw.cli.app`."""
