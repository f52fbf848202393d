"""The ``qnm-hw`` command line (typer): the app in :mod:`qnm_hw.cli.app`.

Its commands are in :mod:`qnm_hw.cli.commands`, their renderers in :mod:`qnm_hw.cli.render`.
"""
