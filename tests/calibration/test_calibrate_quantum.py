"""Quantum calibration jobs against devices whose noise is known."""

import json

import numpy as np
import pytest
from qiskit import QuantumCircuit
from qiskit.transpiler import generate_preset_pass_manager

from qnm_hw.calibration import recommend, run_calibration
from qnm_hw.core.errors import ConfigError
from qnm_hw.hardware.mitigation import ReadoutMitigator
from qnm_hw.hardware.quantum import load_backend
from qnm_hw.hardware.quantum.devices import BAD_EDGE, BAD_QUBIT, default_device
from qnm_hw.hardware.quantum.truth import calibrated_target
from qnm_hw.hardware.record_schema import QuantumDevice
from qnm_hw.hardware.records import load_record, parse_record, shipped_records_dir
from tests.calibration.conftest import write_job, write_profile


def test_readout_recovers_known_confusions_within_4_sigma(known_device, tmp_path):
    profile, truth = known_device
    job = write_job(tmp_path, "readout", shots=4000, correlated_qubits=[[0, 2]])
    done = run_calibration(str(profile), "quantum", str(job), tmp_path / "rec.json")
    path, rec = done.path, done.record
    res = rec.jobs.readout.results
    for q in range(4):
        a, se_a = res["p1_given_0"][q], res["stderr_p1_given_0"][q]
        b, se_b = res["p0_given_1"][q], res["stderr_p0_given_1"][q]
        assert abs(a - truth[q][1][0]) < 4 * se_a + 1e-12, (q, a)
        assert abs(b - truth[q][0][1]) < 4 * se_b + 1e-12, (q, b)
    # The correlated 2-qubit matrix of independent readouts is the tensor product.
    corr = np.array(rec.correlated_readout[0].matrix)
    expected = np.kron(truth[2], truth[0])  # bit 0 = qubit 0 (rightmost)
    se = np.sqrt(expected * (1 - expected) / 4000)
    assert np.all(np.abs(corr - expected) < 4 * se + 1e-12)
    assert rec.sources["readout_confusion"] == "measured"
    # The mitigator takes the record and undoes the measured readout error.
    saved = load_record(path)
    mit = ReadoutMitigator.from_record(saved, [0, 2])
    p_true = np.array([[0.5, 0.0, 0.0, 0.5]])
    noisy = ReadoutMitigator.from_confusion([truth[0], truth[2]]).noisy(p_true)
    assert np.abs(mit.apply(noisy) - p_true).max() < 0.02
    assert np.abs(noisy - p_true).max() > 0.05


def test_gates_job_finds_the_bad_qubit_and_edge_and_the_record_steers_layout(tmp_path):
    job = write_job(
        tmp_path,
        "gates",
        shots=4000,
        single_qubit_lengths=[0, 64, 256, 512],
        two_qubit_lengths=[0, 4, 8, 16],
    )
    rec = run_calibration("aer-noisy", "quantum", str(job), tmp_path / "rec.json").record
    sx = np.array(rec.gate_errors["sx"])
    assert int(np.argmax(sx)) == BAD_QUBIT
    cx = rec.gate_errors["cx"]
    worst = sorted(cx, key=cx.get)[-3:]
    assert f"{min(BAD_EDGE)}-{max(BAD_EDGE)}" in worst
    layout = _layout(calibrated_target(default_device().target, rec))
    assert BAD_QUBIT not in layout
    # aer-noisy can build its whole noise model from the record (the `device` option).
    be = load_backend(
        write_profile(
            tmp_path,
            "from-record",
            "quantum",
            "aer",
            method="density_matrix",
            device=str(tmp_path / "rec.json"),
            max_parallel_threads=1,
        )
    )
    assert be.device.target["sx"][(BAD_QUBIT,)].error == pytest.approx(sx[BAD_QUBIT])


def _line(n: int = 6) -> QuantumCircuit:
    qc = QuantumCircuit(n)
    qc.h(0)
    for i in range(n - 1):
        qc.cx(i, i + 1)
    qc.measure_all()
    return qc


def _layout(target) -> set[int]:
    pm = generate_preset_pass_manager(optimization_level=3, target=target, seed_transpiler=3)
    isa = pm.run(_line())
    return set(isa.layout.final_index_layout()[:6])


@pytest.mark.parametrize("bad", [3, 8])
def test_a_target_built_from_a_record_steers_layout_away_from_a_bad_qubit(bad):
    dev = default_device()
    n = dev.target.num_qubits
    edges = sorted({tuple(sorted(e)) for e in dev.target.build_coupling_map().get_edges()})
    rec = QuantumDevice(
        num_qubits=n,
        coupling_map=[list(e) for e in edges],
        readout_confusion=[[[0.99, 0.01], [0.01, 0.99]]] * n,
        sources={"readout_confusion": "measured"},
        gate_errors={
            "sx": [0.05 if q == bad else 2e-4 for q in range(n)],
            "cx": {f"{a}-{b}": 0.2 if bad in (a, b) else 5e-3 for a, b in edges},
        },
    )
    target = calibrated_target(dev.target, rec)
    assert bad not in _layout(target)
    assert target["cx"][(bad, (bad + 1) % n)].error == 0.2
    # The device's own Target is untouched (and the device's bad qubit 7 is good here).
    assert dev.target["sx"][(bad,)].error < 0.05
    assert target["sx"][(BAD_QUBIT,)].error == 2e-4


def test_mitigation_job_measures_strategies_and_recommend_reads_it(tmp_path):
    job = write_job(
        tmp_path,
        "mitigation",
        shot_budgets=[300],
        repetitions=4,
        ghz_sizes=[2],
        ghz_phases=[0.0],
        qaoa_qubits=2,
        qaoa_instances=1,
        seed=1,
    )
    out = tmp_path / "rec.json"
    readout = write_job(tmp_path, "readout", shots=2000)
    run_calibration("aer-noisy", "quantum", str(readout), out)
    rec = run_calibration("aer-noisy", "quantum", str(job), out).record
    assert set(rec.jobs.names()) == {"readout", "mitigation"}  # merged into the same record
    budget = rec.mitigation.results.budgets[0]
    s = budget.strategies
    assert set(s) == {"raw", "readout", "m3", "zne", "readout+zne", "m3+zne"}
    # Readout error dominates this device's bias, and ZNE's extrapolation multiplies variance
    # (at the same total budget: its shots are split across the scale factors).
    assert s["readout"].bias < s["raw"].bias
    assert s["zne"].analytic_variance > 2 * s["raw"].analytic_variance
    best = min(s, key=lambda k: (s[k].rmse, k.count("+")))
    assert "+".join(budget.recommended) == ("" if best == "raw" else best)
    assert recommend(rec, 300).name == best
    assert recommend(str(out), 10_000).name == best  # nearest budget


def test_shipped_aer_noisy_record_is_fresh_and_used():
    be = load_backend("aer-noisy")
    rec = be.record
    assert rec is not None and rec.backend == "aer-noisy"
    assert set(rec.jobs.names()) == {"readout", "gates", "mitigation"}
    assert be.calibration.origin == "profile"  # no user record here: the shipped one
    # Mitigation uses the measured confusions; the simulated noise stays the device's.
    measured = np.array(rec.readout_confusion[BAD_QUBIT])
    assert np.allclose(be.readout_confusions([BAD_QUBIT])[0], measured)
    assert not np.allclose(measured, be.device_truth.confusions[BAD_QUBIT])
    assert be.truth.provenance["readout_confusion"] == "measured"
    assert recommend(be, 500).name in ("raw", "readout", "m3", "zne", "readout+zne", "m3+zne")
    assert recommend(load_backend("aer-statevector"), 500).names == ()
    assert BAD_QUBIT not in be.compile(_line()).layout[:6]


def test_a_profile_that_changed_is_refused_its_record_unless_forced(tmp_path):
    stale = write_profile(
        tmp_path,
        "aer-noisy",
        "quantum",
        "aer",
        method="density_matrix",
        device="FakeNairobiV2",
        calibration=str(shipped_records_dir() / "aer-noisy.json"),
    )
    with pytest.raises(ConfigError, match="stale.*device"):
        load_backend(stale)
    ok = write_profile(
        tmp_path,
        "aer-noisy-2",
        "quantum",
        "aer",
        method="density_matrix",
        device="default",
        shots=100,
        seed=9,
        calibration="aer-noisy.json",  # non-physical options may differ
    )
    assert load_backend(ok).record is not None
    forced = write_profile(
        tmp_path,
        "aer-noisy-3",
        "quantum",
        "aer",
        method="statevector",
        device="default",
        calibration="aer-noisy.json",
        accept_stale_calibration=True,
    )
    assert load_backend(forced).record is not None


def test_recommend_without_a_mitigation_record_says_what_to_run(tmp_path):
    data = json.loads((shipped_records_dir() / "aer-noisy.json").read_text())
    del data["jobs"]["mitigation"]
    rec = parse_record(data)
    # Measured readout but no mitigation job: readout (it beats raw at every measured budget).
    assert recommend(rec, 500).names == ("readout",)
    rec = rec.merged(sources={**rec.sources, "readout_confusion": "reported"})
    with pytest.raises(ConfigError, match="--job mitigation"):
        recommend(rec, 500)
