"""The matrix's calibrate cells: every job (and all, and no --job) on every profile."""

import pytest

from tests.cli.matrix import Runs, params, run_cell


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return Runs(tmp_path_factory.mktemp("matrix-calibrate"))


@pytest.mark.parametrize("cell", params(lambda c: c.command == "calibrate"))
def test_cell(cell, tmp_path, runs):
    run_cell(cell, tmp_path, runs)
