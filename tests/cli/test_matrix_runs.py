"""The matrix's cells on a trained run or its bundle: evaluate, resume, report, export, port."""

import pytest

from tests.cli.matrix import Runs, on_a_run, params, run_cell


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return Runs(tmp_path_factory.mktemp("matrix-runs"))


@pytest.mark.parametrize("cell", params(on_a_run))
def test_cell(cell, tmp_path, runs):
    run_cell(cell, tmp_path, runs)
