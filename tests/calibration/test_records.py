"""Records are typed and validated where they enter: corrupt, foreign or nonsensical ones are
refused with one line naming the file and the field."""

import copy
import json

import pytest

from qnm_hw.core.errors import ConfigError, FileFormatError
from qnm_hw.hardware.quantum import load_backend
from qnm_hw.hardware.record_schema import NeuroRecord, QuantumRecord
from qnm_hw.hardware.records import (
    MAX_RECORD_BYTES,
    load_record,
    parse_record,
    read_record,
    shipped_records_dir,
    write_record,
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


def _budget(r):
    return r["jobs"]["mitigation"]["results"]["budgets"][0]


#: A hand edit -> the field the one-line refusal names.
NONSENSE = {
    "confusion column sums to 1.03": (
        lambda r: r["readout_confusion"][0][0].__setitem__(
            1, r["readout_confusion"][0][0][1] + 0.03
        ),
        "readout_confusion.0: column 1 sums to 1.03",
    ),
    "negative probability": (
        lambda r: r["readout_confusion"][1].__setitem__(1, [-0.1, 0.98]),
        "readout_confusion.1.1.0",
    ),
    "gate error above 1": (
        lambda r: r["gate_errors"]["sx"].__setitem__(2, 1.5),
        "gate_errors.sx.2",
    ),
    "qubit count as text": (lambda r: r.__setitem__("num_qubits", "ten"), "num_qubits"),
    "qubit count as true": (lambda r: r.__setitem__("num_qubits", True), "num_qubits"),
    "edge not in the device": (
        lambda r: r["gate_errors"]["cx"].__setitem__("0-7", 0.01),
        "gate_errors.cx.0-7: this edge is not in the coupling map",
    ),
    "a gate table of text": (
        lambda r: r["gate_errors"].__setitem__("cx", "low"),
        "gate_errors.cx: must be a per-qubit list or a per-edge table",
    ),
    "coupling to a missing qubit": (
        lambda r: r["coupling_map"].append([3, 42]),
        "coupling_map: names qubit 42",
    ),
    "unknown format version": (
        lambda r: r.__setitem__("format_version", 99),
        "format_version: 99 is unknown",
    ),
    "too few confusion matrices": (
        lambda r: r["readout_confusion"].pop(),
        "readout_confusion: has 9 entries, one per qubit (10)",
    ),
    "bad recommendation": (
        lambda r: _budget(r).__setitem__("recommended", ["pray"]),
        "jobs.mitigation.results.budgets.0.recommended",
    ),
    "recommendation not names (the fuzz test found a TypeError)": (
        lambda r: _budget(r).__setitem__("recommended", [1]),
        "jobs.mitigation.results.budgets.0.recommended.0",
    ),
    "unknown strategy": (
        lambda r: _budget(r)["strategies"].__setitem__(
            "pray", {"rmse": 1, "bias": 0, "variance": 0}
        ),
        "jobs.mitigation.results.budgets.0.strategies.pray",
    ),
    "t1 of zero": (lambda r: r["t1"].__setitem__(0, 0.0), "t1.0"),
    "not a record": (
        lambda r: r.__setitem__("format", "something-else"),
        "not a calibration record",
    ),
    "a source nobody writes": (lambda r: r["sources"].__setitem__("t1", "guessed"), "sources.t1"),
    "a key no job writes": (
        lambda r: r.__setitem__("scales", {"hidden": 2.0}),
        "scales: unknown key",
    ),
    "correlated qubits twice": (
        lambda r: r["correlated_readout"][0].__setitem__("qubits", [0, 0, 1]),
        "correlated_readout.0.qubits: must be distinct",
    ),
    "fingerprint not hex": (lambda r: r.__setitem__("fingerprint", "x" * 64), "fingerprint"),
}


@pytest.mark.parametrize("edit", sorted(NONSENSE))
def test_hand_edited_nonsense_is_one_line_naming_the_file_and_field(good, tmp_path, edit):
    rec = copy.deepcopy(good)
    change, field = NONSENSE[edit]
    change(rec)
    path = _write(tmp_path, rec)
    with pytest.raises(FileFormatError) as info:
        read_record(path)
    msg = str(info.value)
    assert msg.startswith(f"calibration record {path}: ") and "\n" not in msg
    assert field in msg, msg
    with pytest.raises(FileFormatError, match="re-run `qnm-hw calibrate`"):
        parse_record(rec)


@pytest.mark.parametrize("path", sorted(shipped_records_dir().glob("*.json")), ids=lambda p: p.name)
def test_every_shipped_record_loads_typed_and_writes_back_the_same_json(path, tmp_path):
    rec = read_record(path)
    assert isinstance(rec, QuantumRecord if rec.kind == "quantum" else NeuroRecord)
    assert rec.jobs.names() and len(rec.fingerprint) == 64
    # Backward compatible on disk: reading and writing a record changes nothing in it.
    assert rec.to_json() == json.loads(path.read_text())
    again = read_record(write_record(tmp_path / path.name, rec))
    assert again == rec


def test_a_neuromorphic_record_is_typed_too():
    rec = read_record(shipped_records_dir() / "loihi-emu.json")
    assert isinstance(rec, NeuroRecord) and set(rec.scale_factors) == {"hidden", "guard"}
    bad = rec.to_json() | {"scale_factors": {"hiden": 1.0}}
    with pytest.raises(FileFormatError, match="scale_factors.hiden"):
        parse_record(bad, "loihi.json")
    with pytest.raises(FileFormatError, match="scale_factors.hidden"):
        parse_record(rec.to_json() | {"scale_factors": {"hidden": 1e9}}, "loihi.json")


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
    assert load_record(SHIPPED, other, force=True).backend == "aer-noisy"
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
    assert rec.backend == "known" and rec.sources["readout_confusion"] == "measured"
    assert len(rec.fingerprint) == 64 and rec.versions["qiskit"]
    # The job's own one-line summary, not its inner dict.
    assert "readout" in r.stdout and "worst P(0|1)" in r.stdout and "{" not in r.stdout
