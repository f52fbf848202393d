"""Records go where the user says, and every quantum backend takes one (IBM local mode too)."""

import json
import subprocess

import numpy as np
import pytest

from qnm_hw.calibration import recommend, run_calibration
from qnm_hw.calibration.circuits import qubits_in_use
from qnm_hw.calibration.registry import job_list
from qnm_hw.hardware.quantum import load_backend
from qnm_hw.hardware.records import load_record, shipped_records_dir, user_records_dir
from tests.calibration.conftest import write_job, write_profile
from tests.conftest import ROOT
from tests.runs.conftest import write_tiny


def _git_status() -> str:
    return subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=all"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout


def test_calibrate_without_out_writes_the_user_data_folder_not_the_package(
    cli, tmp_path, monkeypatch
):
    job = write_job(tmp_path, "readout", shots=300)
    before = _git_status()
    xdg = tmp_path / "xdg"
    r = cli(
        "calibrate", "--quantum", "aer-noisy", "--job", str(job), env={"XDG_DATA_HOME": str(xdg)}
    )
    assert r.code == 0, r.stderr
    assert _git_status() == before  # nothing in the package (or the repo) changed
    rec = json.loads((xdg / "qnm-hw" / "calibration" / "aer-noisy.json").read_text())
    assert rec["sources"]["readout_confusion"] == "measured" and "readout" in rec["jobs"]
    monkeypatch.setenv("XDG_DATA_HOME", str(xdg))
    assert user_records_dir() == xdg / "qnm-hw" / "calibration"
    assert rec["jobs"]["readout"]["source"] == str(job)  # a user's job file: its path


def test_shipped_records_name_no_folder_of_the_machine_that_measured_them():
    assert job_list("quantum", "readout")[0].source == "shipped:readout.toml"
    for path in shipped_records_dir().glob("*.json"):
        for name, job in json.loads(path.read_text())["jobs"].items():
            assert job["source"].startswith("shipped:"), (path.name, name, job["source"])


def test_ibm_local_mode_is_calibrated_and_auto_resolves_on_its_record(tmp_path):
    prof = write_profile(
        tmp_path,
        "ibm-manila",
        "quantum",
        "ibm-runtime",
        local_fake_backend="FakeManilaV2",
        mode="job",
        seed=4,
    )
    # Without a record, auto cannot resolve on IBM Runtime; the message says what to run.
    with pytest.raises(Exception, match="calibrate --quantum ibm-manila --job readout"):
        recommend(load_backend(prof), 500)
    job = write_job(tmp_path, "readout", shots=3000)
    out = tmp_path / "manila.json"
    done = run_calibration(str(prof), "quantum", str(job), out)
    rec = done.record
    assert done.path == out and rec.implementation == "ibm-runtime"
    assert rec.readout_qubits == [0, 1, 2, 3, 4]
    be = load_backend(prof, calibration=out)
    assert be.truth.provenance["readout_confusion"] == "measured"
    np.testing.assert_allclose(be.readout_confusions([3])[0], rec.readout_confusion[3])
    assert recommend(be, 500).names == ("readout",)
    # The record is this backend's: a record of another device is refused.
    other = write_profile(
        tmp_path, "ibm-lima", "quantum", "ibm-runtime", local_fake_backend="FakeLimaV2"
    )
    with pytest.raises(Exception, match="stale"):
        load_record(out, load_backend(other))


@pytest.mark.slow
def test_large_devices_are_calibrated_on_the_qubits_in_use(tmp_path):
    prof = write_profile(
        tmp_path, "aer-torino", "quantum", "aer", method="density_matrix", device="FakeTorino"
    )
    be = load_backend(prof)
    qubits = qubits_in_use(be)
    assert len(qubits) == 6 and all(0 <= q < 133 for q in qubits)
    line = be.compile(__import__("qiskit").QuantumCircuit(6))
    assert len(line.measured_qubits) == 6
    assert qubits_in_use(be, [5, 9]) == [5, 9]


@pytest.mark.slow
def test_ibm_local_mode_on_faketorino_end_to_end(cli, tmp_path):
    """The issue's done-means on the shipped ibm-local profile (FakeTorino, 133 qubits)."""
    job = write_job(tmp_path, "readout", shots=1000)
    out = tmp_path / "torino.json"
    r = cli("calibrate", "--quantum", "ibm-local", "--job", str(job), "--out", str(out))
    assert r.code == 0, r.stderr
    rec = json.loads(out.read_text())
    assert len(rec["readout_qubits"]) == 6 and rec["num_qubits"] == 133
    cfg = tmp_path / "run.toml"
    cfg.write_text(
        'algo = "hybrid"\nseed = 0\n[env]\nsize = [12, 12, 4]\nn_agents = 2\nmax_cycles = 6\n'
        '[quantum]\nmitigation = "auto"\nreplan_every = 3\nshots = 200\n'
        '[neuro]\nbackend = "torch-lif"\nn_hidden = 16\nsteps_per_decision = 5\n'
        "[train]\nepisodes = 1\neval_every = 1\neval_episodes = 1\n"
    )
    args = ["train", "--config", str(cfg), "--quantum", "ibm-local"]
    r = cli(*args, "--calibration", str(out), "--out", str(tmp_path / "run"))
    assert r.code == 0, r.stderr
    run_cfg = (tmp_path / "run" / "config.toml").read_text()
    assert f'calibration = "{out}"' in run_cfg  # the user's record, not the shipped one


def test_the_shipped_ibm_local_profile_resolves_auto_on_its_shipped_record():
    """`--quantum ibm-local` alone is enough: the profile names a record measured on it."""
    be = load_backend("ibm-local")
    shipped = shipped_records_dir() / "ibm-local.json"
    assert be.truth.provenance["record"] == str(shipped)
    assert be.truth.provenance["readout_confusion"] == "measured"
    rec = load_record(shipped, be)  # not stale for this backend and these library versions
    assert rec.jobs.readout.settings["shots"] == 4000
    # It measured exactly the qubits the planner's circuit is laid out on (with it applied).
    assert qubits_in_use(be) == rec.readout_qubits
    assert recommend(be, 500).names == ("readout",)


@pytest.mark.slow
def test_run_demo_on_ibm_local_with_one_flag(cli, tmp_path):
    """`qnm-hw run --preset demo --quantum ibm-local` (tiny settings) trains, evaluates, reports."""
    cfg = write_tiny(tmp_path / "tiny.toml", episodes=1)
    args = ("--preset", "demo", "--config", str(cfg), "--quantum", "ibm-local", "--episodes", "1")
    r = cli("run", *args, "--out", str(tmp_path / "run"))
    assert r.code == 0, r.stderr
    run_cfg = (tmp_path / "run" / "config.toml").read_text()
    assert 'backend = "ibm-local"' in run_cfg and 'mitigation = "auto"' in run_cfg
    assert (tmp_path / "run" / "report.md").is_file()


def test_calibration_flag_lands_in_the_run_config_as_an_absolute_path(cli, tmp_path):
    rec = tmp_path / "rec.json"
    rec.write_text("{}")
    r = cli("show-config", "--quantum", "ibm-local", "--calibration", "rec.json", cwd=tmp_path)
    assert r.code == 0, r.stderr
    assert f'calibration = "{rec.resolve()}"' in r.stdout
    # A bad record is refused when the backend loads it: one line, exit 2.
    cfg = tmp_path / "c.toml"
    cfg.write_text('[quantum]\nbackend = "aer-noisy"\n')
    r = cli("train", "--config", str(cfg), "--calibration", str(rec), "--out", str(tmp_path / "r"))
    assert r.code == 2 and "calibration record" in r.stderr
