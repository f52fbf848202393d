"""The calibrate -> run loop closes: a record `qnm-hw calibrate` writes without --out is the one
the next run on that backend uses, unless the run names another; the run folder says which."""

import hashlib
import json

from qnm_hw.hardware.records import shipped_records_dir
from tests.calibration.conftest import write_job

SHIPPED = shipped_records_dir() / "aer-noisy.json"

#: The tiny run of tests/calibration/test_calibrate_any_backend.py (seconds, not minutes).
TINY = (
    'algo = "hybrid"\nseed = 0\n[env]\nsize = [12, 12, 4]\nn_agents = 2\nmax_cycles = 6\n'
    '[quantum]\nbackend = "aer-noisy"\nmitigation = "auto"\nreplan_every = 3\nshots = 100\n'
    '[neuro]\nbackend = "torch-lif"\nn_hidden = 16\nsteps_per_decision = 5\n'
    "[train]\nepisodes = 1\neval_every = 1\neval_episodes = 1\n"
)


def _quantum_session(run) -> dict:
    return json.loads((run / "provenance.json").read_text())["sessions"][-1]["hardware"]["quantum"]


def test_a_run_uses_the_record_calibrate_just_wrote(cli, tmp_path, user_data):
    job = write_job(tmp_path, "readout", shots=200)
    r = cli("calibrate", "--quantum", "aer-noisy", "--job", str(job))
    assert r.code == 0, r.stderr
    mine = user_data / "qnm-hw" / "calibration" / "aer-noisy.json"
    assert "the next runs on aer-noisy use this record" in r.stdout
    (tmp_path / "run.toml").write_text(TINY)
    r = cli("train", "--config", str(tmp_path / "run.toml"), "--out", str(tmp_path / "run"))
    assert r.code == 0, r.stderr
    q = _quantum_session(tmp_path / "run")
    assert q["record"]["path"] == str(mine) and q["record"]["origin"] == "user"
    assert q["record"]["sha256"] == hashlib.sha256(mine.read_bytes()).hexdigest()
    # The new record has readout but no mitigation job: auto resolves to readout with it.
    assert q["mitigation"] == {"setting": "auto", "resolved": "readout"}
    assert len(q["layout"]["initial_layout"]) == 6 and q["layout"]["optimization_level"] == 3
    session = json.loads((tmp_path / "run" / "provenance.json").read_text())["sessions"][-1]
    assert session["library_versions"]["qiskit-aer"] and "commit" in session
    # One line at the start says the same.
    line = next(ln for ln in r.stderr.splitlines() if ln.startswith("hardware: "))
    assert f"quantum aer-noisy: record {mine} (user, sha256 {q['record']['sha256'][:12]})" in line
    assert "mitigation auto -> readout" in line


def test_a_record_named_on_the_command_line_wins(cli, tmp_path, user_data):
    mine = user_data / "qnm-hw" / "calibration" / "aer-noisy.json"
    mine.parent.mkdir(parents=True)
    mine.write_bytes(SHIPPED.read_bytes())  # a valid user record (the shipped one's bytes)
    (tmp_path / "run.toml").write_text(TINY)
    args = ("train", "--config", str(tmp_path / "run.toml"), "--out", str(tmp_path / "run"))
    r = cli(*args, "--calibration", str(SHIPPED))
    assert r.code == 0, r.stderr
    q = _quantum_session(tmp_path / "run")
    assert q["record"]["path"] == str(SHIPPED) and q["record"]["origin"] == "explicit"
    assert q["record"]["sha256"] == hashlib.sha256(SHIPPED.read_bytes()).hexdigest()
