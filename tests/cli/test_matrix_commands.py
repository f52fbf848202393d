"""The matrix's other cells (every command not in the calibrate or run files, new ones too)."""

import pytest

from tests.cli.matrix import Runs, cells, commands, on_a_run, params, run_cell


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return Runs(tmp_path_factory.mktemp("matrix-commands"))


@pytest.mark.parametrize("cell", params(lambda c: c.command != "calibrate" and not on_a_run(c)))
def test_cell(cell, tmp_path, runs):
    run_cell(cell, tmp_path, runs)


def test_the_matrix_covers_every_command_and_every_profile_of_each_kind_it_takes():
    from qnm_hw.core.registry import list_profiles

    all_cells = cells()
    assert {c.command for c in all_cells} == set(commands())
    for name in ("run", "train", "evaluate", "port", "show-config", "export", "compare"):
        covered = {p for c in all_cells if c.command == name for p in (c.quantum, c.neuro)}
        assert covered == {p.name for p in list_profiles()}, name
    calibrate = {(c.profile, c.job) for c in all_cells if c.command == "calibrate"}
    assert ("loihi-emu", "quantization") in calibrate and ("aer-noisy", "") in calibrate
