"""Calibration job files: [settings] checked against each job's own model on load."""

import pytest

from qnm_hw.calibration.registry import job_names, load_job
from qnm_hw.core.errors import ConfigError
from tests.calibration.conftest import write_job


@pytest.mark.parametrize("name", ["readout", "gates", "mitigation", "quantization", "timing"])
def test_shipped_jobs_load_with_their_settings_as_written(name):
    job = load_job(name)
    assert name in job_names() and job.name == name and job.source == f"shipped:{name}.toml"
    assert isinstance(job.settings, job.job.Settings) and isinstance(job.given, dict)


@pytest.mark.parametrize(
    ("name", "settings", "needle"),
    [
        ("readout", {}, "shots"),  # required
        ("readout", {"shots": 0}, "shots"),
        ("readout", {"shots": True, "correlated_qubits": [[0]]}, "shots"),
        (
            "gates",
            {"shots": 10, "single_qubit_lengths": [0, 4], "two_qubit_lengths": [0, 2, 4]},
            "single_qubit_lengths",
        ),
        ("mitigation", {"repetitions": 2, "shotz": 5}, "shotz: unknown key"),
        ("quantization", {"hidden_factors": [1.0, 0.0]}, "hidden_factors"),
        ("quantization", {"guard_factors": []}, "guard_factors"),
        ("timing", {"network": {"n_hiden": 8}}, "n_hiden: unknown key"),
        ("timing", {"observations": {"size": [20, 20]}}, "size"),
    ],
)
def test_bad_settings_are_one_clear_error(tmp_path, name, settings, needle):
    path = write_job(tmp_path, name, **settings)
    with pytest.raises(ConfigError) as info:
        load_job(str(path))
    msg = str(info.value)
    assert needle in msg and "\n" not in msg and str(path) in msg
