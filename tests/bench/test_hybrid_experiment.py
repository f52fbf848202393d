"""bench.hybrid_experiment: a stage rerun over its own work folder reuses the runs it finds."""

import pytest

from bench import hybrid_experiment


@pytest.mark.slow
def test_a_rerun_reuses_finished_runs(tmp_path, capsys):
    args = ["--preset", "demo", "--stage", "train", "--seeds", "0", "--episodes", "2"]
    args += ["--ablations", "", "--work", str(tmp_path)]
    hybrid_experiment.main(args)
    assert "hybrid seed 0: trained" in capsys.readouterr().out
    hybrid_experiment.main(args)  # the run's saved config matches the planned one
    assert "hybrid seed 0: reused" in capsys.readouterr().out
    assert (tmp_path / "results" / "experiment.md").is_file()
