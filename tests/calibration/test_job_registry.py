"""Calibration jobs are found through the registry: a job a package registers is a --job.

The plugin below is a real quantum job (it measures P(1) after an X on one qubit), declared the
way a third-party package declares one: an entry point in the group ``qnm_hw.calibration_jobs``
of an installed distribution (here a ``.dist-info`` folder on the CLI's ``PYTHONPATH``).
"""

import json
import os

import numpy as np
import pytest

from qnm_hw.calibration import CalibrationJob, register_job, run_calibration
from qnm_hw.calibration import registry as reg
from qnm_hw.calibration.base import JobResult, Results
from qnm_hw.calibration.readout import ReadoutJob
from qnm_hw.core.config import Section
from qnm_hw.core.errors import ConfigError
from qnm_hw.hardware.neuromorphic import NetworkSpec
from qnm_hw.hardware.records import read_record
from tests.calibration.conftest import write_job
from tests.conftest import assert_clean_user_error

PLUGIN = '''
from typing import ClassVar

import numpy as np
from qiskit import QuantumCircuit

from qnm_hw.calibration.base import CalibrationJob, JobResult, Results
from qnm_hw.core.config import Section


class FlipSettings(Section):
    shots: int = 200
    qubit: int = 0


class FlipResults(Results):
    qubit: int
    p1: float


class FlipJob(CalibrationJob):
    """P(read 1) after an X on one qubit, through the backend's own compile and run."""

    name = "flip"
    kind = "quantum"
    description = "P(1) after X"
    order = 50
    Settings: ClassVar[type[Section]] = FlipSettings

    def run(self, backend, settings, record, context):
        qc = QuantumCircuit(backend.target.num_qubits, 1)
        qc.x(settings.qubit)
        qc.measure(settings.qubit, 0)
        (counts,) = backend.run_compiled([(qc, np.zeros((1, 0)))], [settings.shots])
        p1 = float(counts[0][1] / settings.shots)
        return JobResult(settings.model_dump(), {"counts": counts[0].tolist()},
                         FlipResults(qubit=settings.qubit, p1=p1))

    def merge(self, record, result):
        return record

    def summary(self, result):
        return f"P(1) after X on q{result.results.qubit}: {result.results.p1:.3f}"
'''


def _plugin_package(folder):
    """A distribution on ``folder`` that declares the job ``flip`` as an entry point."""
    (folder / "flip_job.py").write_text(PLUGIN)
    info = folder / "flip_job-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: flip-job\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[qnm_hw.calibration_jobs]\nflip = flip_job:FlipJob\n")
    return {"PYTHONPATH": os.pathsep.join([str(folder), os.environ.get("PYTHONPATH", "")])}


def test_a_job_a_package_declares_is_a_calibrate_job(cli, tmp_path):
    env = _plugin_package(tmp_path)
    out = tmp_path / "r.json"
    r = cli("calibrate", "--quantum", "aer-noisy", "--job", "flip", "--out", str(out), env=env)
    assert r.code == 0, r.stderr
    assert "P(1) after X on q0:" in r.stdout  # the job's own summary
    rec = json.loads(out.read_text())
    assert set(rec["jobs"]) == {"flip"} and 0.8 < rec["jobs"]["flip"]["results"]["p1"] <= 1.0
    assert read_record(out).jobs.entries()["flip"].source == "defaults:flip"
    # Unknown names list the registered jobs, the plugin's among them.
    r = cli("calibrate", "--quantum", "aer-noisy", "--job", "flop", "--out", str(out), env=env)
    assert_clean_user_error(r, "unknown calibration job 'flop'", "flip")


class _Echo(CalibrationJob):
    """A neuromorphic job in this process that records the network's input width."""

    name = "echo-width"
    kind = "neuromorphic"
    order = 5
    Settings = Section  # no settings

    def run(self, backend, settings, record, context):
        spec, x = context.network_and_inputs({})
        return JobResult({}, None, _EchoResults(n_in=spec.n_in, rows=len(x)))

    def merge(self, record, result):
        return record

    def summary(self, result):
        return f"{result.results.n_in} inputs"


class _EchoResults(Results):
    n_in: int
    rows: int


@pytest.fixture
def own_registry(monkeypatch):
    monkeypatch.setattr(reg, "_LOCAL_JOBS", {})
    reg.job_class.cache_clear()
    yield
    reg.job_class.cache_clear()


def test_a_job_registered_in_process_runs_in_its_order(own_registry, tmp_path):
    register_job(_Echo)
    assert [j.name for j in reg.jobs_of("neuromorphic")] == ["echo-width", "quantization", "timing"]
    spec = NetworkSpec.random(7, 8, 3, seed=0, steps=5)
    x = np.zeros((4, 7), dtype=np.float32)
    done = run_calibration(
        "torch-lif", "neuromorphic", "echo-width", tmp_path / "e.json", network=spec, inputs=x
    )
    assert [(j.name, j.summary(r)) for j, r in done.ran] == [("echo-width", "7 inputs")]
    assert read_record(tmp_path / "e.json").jobs.entries()["echo-width"].results == {
        "n_in": 7,
        "rows": 4,
    }
    with pytest.raises(ConfigError, match="taken"):
        register_job(ReadoutJob)  # an installed job's name is never rebound
    with pytest.raises(ConfigError, match="CalibrationJob subclass"):
        register_job(dict)


def test_every_shipped_job_file_names_a_registered_job_of_its_kind():
    for path in sorted(reg.jobs_dir().glob("*.toml")):
        job = reg.load_job(path.stem)
        assert job.job.kind in ("quantum", "neuromorphic") and job.source == f"shipped:{path.name}"
    assert [j.name for j in reg.jobs_of("quantum")] == ["readout", "gates", "mitigation"]


def test_a_job_file_for_the_other_kind_is_refused(tmp_path):
    path = write_job(tmp_path, "timing", n_agents=2)
    with pytest.raises(ConfigError, match="timing is a neuromorphic job: use --neuro"):
        reg.job_list("quantum", str(path))
