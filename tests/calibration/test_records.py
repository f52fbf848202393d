"""Records are validated on every load: corrupt, foreign or nonsensical ones are refused."""

import copy
import json

import pytest

from qnm_hw.core.errors import ConfigError, FileFormatError
from qnm_hw.hardware.quantum import load_backend
from qnm_hw.hardware.records import (
    MAX_RECORD_BYTES,
    load_record,
    read_record,
    shipped_records_dir,
    validate_record,
)
from tests.conftest import assert_clean_user_error

SHIPPED = shipped_records_dir() / "aer-noisy.json"


@pytest.fixture(scope="module")
def good():
    return json.loads(SHIPPED.read_text())


def _write(tmp_path, rec, name="rec.json"):
    p = tmp_path / name
    p.write_text(json.dumps(rec))
    return p


NONSENSE = {
    "confusion column sums to 1.2": lambda r: r["readout_confusion"][0][0].__setitem__(0, 1.17),
    "negative probability": lambda r: (
        r["readout_confusion"][1].__setitem__(0, [1.1, 0.02])
        or r["readout_confusion"][1].__setitem__(1, [-0.1, 0.98])
    ),
    "gate error above 1": lambda r: r["gate_errors"]["sx"].__setitem__(2, 1.5),
    "qubit count as text": lambda r: r.__setitem__("num_qubits", "ten"),
    "edge not in the device": lambda r: r["gate_errors"]["cx"].__setitem__("0-7", 0.01),
    "coupling to a missing qubit": lambda r: r["coupling_map"].append([3, 42]),
    "unknown format version": lambda r: r.__setitem__("format_version", 99),
    "too few confusion matrices": lambda r: r["readout_confusion"].pop(),
    "bad recommendation": lambda r: r["jobs"]["mitigation"]["results"]["budgets"][0].__setitem__(
        "recommended", ["pray"]
    ),
    "recommendation not names (the fuzz test found a TypeError)": lambda r: r["jobs"]["mitigation"][
        "results"
    ]["budgets"][0].__setitem__("recommended", [1]),
    "t1 of zero": lambda r: r["t1"].__setitem__(0, 0.0),
    "not a record": lambda r: r.__setitem__("format", "something-else"),
}


@pytest.mark.parametrize("edit", sorted(NONSENSE))
def test_hand_edited_nonsense_is_rejected(good, tmp_path, edit):
    rec = copy.deepcopy(good)
    NONSENSE[edit](rec)
    with pytest.raises(FileFormatError):
        validate_record(rec)
    with pytest.raises(FileFormatError, match="calibration record"):
        read_record(_write(tmp_path, rec))


def test_nan_truncated_and_oversized_records_are_rejected(good, tmp_path):
    text = SHIPPED.read_text()
    (tmp_path / "nan.json").write_text(text.replace("0.011175", "NaN", 1))
    with pytest.raises(FileFormatError, match="not valid JSON"):
        read_record(tmp_path / "nan.json")
    (tmp_path / "cut.json").write_text(text[: len(text) // 2])
    with pytest.raises(FileFormatError, match="not valid JSON"):
        read_record(tmp_path / "cut.json")
    (tmp_path / "big.json").write_bytes(b" " * (MAX_RECORD_BYTES + 1))
    with pytest.raises(FileFormatError, match="limit"):
        read_record(tmp_path / "big.json")
    with pytest.raises(ConfigError, match="does not exist"):
        read_record(tmp_path / "missing.json")


def test_a_record_from_another_backend_is_stale(good, tmp_path):
    other = load_backend("aer-statevector")
    with pytest.raises(ConfigError, match="stale for backend 'aer-statevector'.*--force"):
        load_record(SHIPPED, other)
    assert load_record(SHIPPED, other, force=True)["backend"] == "aer-noisy"
    rec = copy.deepcopy(good)
    rec["versions"]["qiskit-aer"] = "0.1.0"
    with pytest.raises(ConfigError, match="qiskit-aer 0.1.0"):
        load_record(_write(tmp_path, rec), load_backend("aer-noisy"))
    neuro = json.loads((shipped_records_dir() / "loihi-emu.json").read_text())
    with pytest.raises(ConfigError, match="neuromorphic record"):
        load_record(_write(tmp_path, neuro, "n.json"), load_backend("aer-noisy"))


@pytest.mark.slow
def test_cli_refuses_a_corrupt_record_it_should_extend(cli, tmp_path):
    bad = tmp_path / "rec.json"
    bad.write_text('{"format": "qnm-hw-calibration-record", "format_version": 1')
    r = cli("calibrate", "--quantum", "aer-noisy", "--job", "readout", "--out", str(bad))
    assert_clean_user_error(r, "--force")
    r = cli("calibrate", "--quantum", "aer-noisy", "--neuro", "loihi-emu")
    assert_clean_user_error(r, "exactly one")
    r = cli("calibrate", "--neuro", "loihi-emu", "--job", "readout")
    assert_clean_user_error(r, "quantum job")


def test_cli_writes_a_record(cli, tmp_path, known_device):
    from tests.calibration.conftest import write_job

    profile, _ = known_device
    out = tmp_path / "cli-rec.json"
    job = write_job(tmp_path, "readout", shots=500)
    r = cli("calibrate", "--quantum", str(profile), "--job", str(job), "--out", str(out))
    assert r.code == 0, r.stderr
    # Off a terminal: a start line and one line per finished job, with elapsed time and ETA.
    assert "calibration jobs: 1 job(s) to go" in r.stderr
    assert "calibration jobs: job 1/1  all done  (elapsed" in r.stderr and "ETA" in r.stderr
    rec = read_record(out)
    assert rec["backend"] == "known" and rec["sources"]["readout_confusion"] == "measured"
    assert len(rec["fingerprint"]) == 64 and rec["versions"]["qiskit"]
