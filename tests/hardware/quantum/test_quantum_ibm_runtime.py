import importlib.util
import logging

import numpy as np
import pytest
from qiskit import QuantumCircuit
from qiskit.circuit import Parameter
from qiskit.quantum_info import SparsePauliOp

from qnm_hw.core.errors import BackendUnavailable
from qnm_hw.core.registry import load_profile, resolve
from qnm_hw.hardware.mitigation import Readout, Stack
from qnm_hw.hardware.quantum import load_backend
from qnm_hw.hardware.quantum.ibm_runtime import IBMRuntimeBackend, IBMRuntimeOptions

MARKER = "qnmhw-MARKER-token-9f8e7d"


def profile(tmp_path, **options):
    lines = [f"{k} = {v!r}".replace("'", '"') for k, v in options.items()]
    path = tmp_path / "ibm-test.toml"
    path.write_text(
        'name = "ibm-test"\nkind = "quantum"\nimplementation = "ibm-runtime"\n'
        'description = "test"\n[options]\n' + "\n".join(lines) + "\n"
    )
    return path


@pytest.mark.parametrize("mode", ["job", "batch", "session"])
def test_local_testing_mode_runs_a_pub_end_to_end(tmp_path, mode, monkeypatch):
    journal = tmp_path / "jobs.jsonl"
    be = load_backend(
        profile(tmp_path, local_fake_backend="FakeManilaV2", mode=mode, journal=str(journal))
    )
    assert isinstance(be, IBMRuntimeBackend) and be.target.num_qubits == 5
    theta = Parameter("t")
    qc = QuantumCircuit(2)
    qc.rx(theta, 0)
    qc.cx(0, 1)

    from qiskit_ibm_runtime.fake_provider.local_runtime_job import LocalRuntimeJob

    real_result = LocalRuntimeJob.result
    seen_before_wait = []

    def result(self, *a, **k):
        seen_before_wait.append(self.job_id() in journal.read_text())
        return real_result(self, *a, **k)

    monkeypatch.setattr(LocalRuntimeJob, "result", result)
    with be:
        counts = be.sample_counts(qc, [[0.0], [np.pi]], shots=400)
    assert counts.shape == (2, 4) and np.all(counts.sum(axis=1) == 400)
    assert counts[0, 0] > 300 and counts[1, 3] > 300  # |00> then |11>, through device noise
    assert seen_before_wait == [True]
    jobs = be.recorded_jobs()
    assert len(jobs) == 1 and jobs[0]["backend"] == "fake_manila" and jobs[0]["shots"] == [400]


def test_local_mode_expectation_with_readout_mitigation(tmp_path):
    be = load_backend(profile(tmp_path, local_fake_backend="FakeManilaV2", mode="job"))
    qc = QuantumCircuit(2)
    qc.h(0)
    qc.cx(0, 1)
    res = Stack(Readout()).execute(be, qc, SparsePauliOp("ZZ"), shots=4000)
    assert abs(res.stages["readout"][0] - 1) < abs(res.raw[0] - 1)
    assert res.circuits == 1 and res.shots == 4000
    with pytest.raises(Exception, match="exact probabilities"):
        be.probabilities(qc)


def test_missing_package_message(monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util,
        "find_spec",
        lambda name, *a: None if name == "qiskit_ibm_runtime" else real(name, *a),
    )
    avail = IBMRuntimeBackend.availability(IBMRuntimeOptions())
    assert not avail.ok
    assert "pip install 'qnm-hw[ibm]'" in avail.reason and "QISKIT_IBM_TOKEN" in avail.reason


def test_missing_account_message(tmp_path, monkeypatch):
    monkeypatch.delenv("QISKIT_IBM_TOKEN", raising=False)
    empty = tmp_path / "qiskit"
    empty.mkdir()
    account_file = str(empty / "qiskit-ibm.json")
    path = profile(tmp_path, account_file=account_file)
    with pytest.raises(BackendUnavailable, match="no IBM Quantum account") as err:
        load_backend(path)
    assert "save_account" in str(err.value) and "--quantum ibm-local" in str(err.value)
    assert "local_fake_backend" not in str(err.value)  # a flag to try, not a profile to edit
    # The runtime's own AccountNotFoundError gets the same message.
    _, options = resolve(load_profile(path))
    with pytest.raises(BackendUnavailable, match="no IBM Quantum account"):
        IBMRuntimeBackend._connect(options)


def test_no_network_is_reported_as_such_and_the_token_never_leaks(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("QISKIT_IBM_TOKEN", MARKER)
    # Offline here anyway; the dead proxy makes the failure immediate and certain elsewhere.
    monkeypatch.setenv("HTTPS_PROXY", "http://127.0.0.1:9")
    monkeypatch.setenv("https_proxy", "http://127.0.0.1:9")
    (tmp_path / "qiskit").mkdir()
    path = profile(tmp_path, account_file=str(tmp_path / "qiskit" / "qiskit-ibm.json"))
    caplog.set_level(logging.DEBUG)
    with pytest.raises(BackendUnavailable, match="no network") as err:
        load_backend(path)
    text = str(err.value)
    assert MARKER not in text and MARKER not in repr(err.value)
    assert MARKER not in caplog.text
    assert err.value.__cause__ is None and err.value.__suppress_context__


def test_other_runtime_errors_are_redacted():
    from qnm_hw.hardware.quantum.ibm_runtime import _is_network_failure, _redact

    assert _redact(f"bad token {MARKER} here", MARKER) == "bad token *** here"
    try:
        try:
            raise ConnectionError("dns")
        except ConnectionError as inner:
            raise RuntimeError("Unable to retrieve instances") from inner
    except RuntimeError as outer:
        assert _is_network_failure(outer)
    assert not _is_network_failure(ValueError("invalid token"))
