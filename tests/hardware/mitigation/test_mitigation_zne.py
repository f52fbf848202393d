import numpy as np
import pytest
from mitiq.zne.inference import PolyFactory
from qiskit import QuantumCircuit
from qiskit.quantum_info import SparsePauliOp
from qiskit.transpiler import generate_preset_pass_manager

from qnm_hw.hardware.mitigation.zne import (
    FoldedCompiler,
    ZNEConfig,
    extrapolation_weights,
    folded_circuits,
)


def ghz(n):
    qc = QuantumCircuit(n)
    qc.h(0)
    for i in range(n - 1):
        qc.cx(i, i + 1)
    return qc


def two_qubit_gates(qc):
    return sum(1 for inst in qc.data if inst.operation.num_qubits == 2)


def test_extrapolation_weights_are_richardson_and_match_mitiq():
    w = extrapolation_weights((1, 2, 3), 2)
    np.testing.assert_allclose(w, [3, -3, 1], atol=1e-12)
    vals = [0.8, 0.66, 0.55]
    assert w @ vals == pytest.approx(PolyFactory.extrapolate([1, 2, 3], vals, order=2))


def test_fold_then_level0_compile_keeps_the_folds(noisy_backend):
    compiled = noisy_backend.compile(ghz(4))
    base = two_qubit_gates(compiled.isa)
    circuits = folded_circuits(
        compiled.isa, FoldedCompiler(noisy_backend.target), ZNEConfig(seed=1), seed=1
    )
    counts = [two_qubit_gates(c) for c in circuits]
    # Scale 3 folds every gate (G G^-1 G); scale 2 folds a random half of all gates.
    assert counts[0] == base and base < counts[1] < counts[2] == 3 * base
    # Same physical qubits are measured: the layout chosen beforehand is kept.
    measured = sorted(noisy_backend.compile(ghz(4)).measured_qubits)
    for c in circuits:
        got = sorted(c.find_bit(i.qubits[0]).index for i in c.data if i.operation.name == "measure")
        assert got == measured
    # The pitfall this avoids: a level-3 compile cancels the folds again.
    pm3 = generate_preset_pass_manager(3, target=noisy_backend.target, seed_transpiler=0)
    assert two_qubit_gates(pm3.run(circuits[2])) <= base


def test_zne_reduces_bias_at_high_shot_counts(noisy_backend):
    qc = ghz(4)
    obs = SparsePauliOp("ZZZZ")
    ro = noisy_backend.expectation_result(qc, obs, shots=400_000, mitigation=("readout",))
    both = noisy_backend.expectation_result(qc, obs, shots=400_000, mitigation=("readout", "zne"))
    assert abs(both.value[0] - 1.0) < abs(ro.value[0] - 1.0)
    assert both.circuits == 3 and both.shots == 3 * 400_000
    assert set(both.stages) == {"raw", "readout", "zne"}
    assert both.scaled_values.shape == (1, 3)
    assert both.scaled_values[0, 0] > both.scaled_values[0, 2]  # more folds, more noise


def test_zne_at_500_shots_pays_in_variance(noisy_backend):
    """Documented trade-off: at 500 shots the ZNE estimate is noisier than the bias it removes.

    Its variance is sum(w^2) = 19 times one run's; over repeated runs its RMS error exceeds
    readout-only mitigation's, which is why the caller gets ``variance`` to choose with.
    """
    qc = ghz(3)
    obs = SparsePauliOp("ZZZ")
    errs_ro, errs_zne = [], []
    for _ in range(8):
        ro = noisy_backend.expectation_result(qc, obs, shots=500, mitigation=("readout",))
        zne = noisy_backend.expectation_result(qc, obs, shots=500, mitigation=("readout", "zne"))
        errs_ro.append(ro.value[0] - 1.0)
        errs_zne.append(zne.value[0] - 1.0)
        assert zne.variance[0] > 10 * ro.variance[0]
    assert np.sqrt(np.mean(np.square(errs_zne))) > np.sqrt(np.mean(np.square(errs_ro)))
