import numpy as np
import pytest
from mitiq.zne.inference import PolyFactory
from qiskit import QuantumCircuit
from qiskit.quantum_info import SparsePauliOp
from qiskit.transpiler import generate_preset_pass_manager

from qnm_hw.core.errors import ValidationError
from qnm_hw.hardware.mitigation import ZNE, Readout, Stack
from qnm_hw.hardware.mitigation.zne import (
    FoldedCompiler,
    allocate_shots,
    choose_order,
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
    w1 = extrapolation_weights((1, 2, 3), 1)
    assert w1 @ vals == pytest.approx(PolyFactory.extrapolate([1, 2, 3], vals, order=1))


def test_shots_are_split_by_weight_and_sum_to_the_budget():
    w = extrapolation_weights((1, 2, 3), 1)  # (4/3, 1/3, -2/3)
    n = allocate_shots(w, 700)
    assert sum(n) == 700 and n[0] > n[2] > n[1] >= 1
    assert allocate_shots(np.ones(3), 10) in ([4, 3, 3], [3, 4, 3], [3, 3, 4])
    with pytest.raises(ValidationError, match="budget"):
        allocate_shots(w, 2)
    # Weighted allocation minimises the variance sum w_j^2 / n_j at a fixed total.
    equal = [700 // 3 + (1 if j < 700 % 3 else 0) for j in range(3)]
    assert np.sum(w**2 / np.array(n)) < np.sum(w**2 / np.array(equal))


def test_order_is_chosen_by_estimated_mse():
    s = (1.0, 2.0, 3.0)
    # A straight line: both orders agree, the linear one has the smaller variance.
    line = np.array([[0.9, 0.8, 0.7]])
    var = np.full((1, 3), 1e-4)
    val, v, order = choose_order(line, var, s, (1, 2))
    assert order[0] == 1 and val[0] == pytest.approx(1.0)
    # Strong curvature measured precisely: the quadratic fit's bias reduction wins.
    curved = np.array([[np.exp(-0.5), np.exp(-1.0), np.exp(-1.5)]]) ** 2
    val, v, order = choose_order(curved, np.full((1, 3), 1e-8), s, (1, 2))
    assert order[0] == 2
    assert abs(val[0] - 1.0) < abs(extrapolation_weights(s, 1) @ curved[0] - 1.0)


def test_bad_zne_settings_are_refused():
    for kwargs in (
        {"scale_factors": (1.0,)},
        {"scale_factors": (2.0, 3.0)},
        {"extrapolation": 3},
        {"allocation": "magic"},
        {"fold": "twice"},
    ):
        with pytest.raises(ValidationError):
            ZNE(**kwargs)
    with pytest.raises(ValidationError, match="unknown ZNE settings"):
        ZNE.from_settings({"order": 2})
    assert ZNE.from_settings(ZNE(extrapolation=2).settings()).extrapolation == 2


def test_fold_then_level0_compile_keeps_the_folds(noisy_backend):
    compiled = noisy_backend.compile(ghz(4))
    base = two_qubit_gates(compiled.isa)
    circuits = folded_circuits(
        compiled.isa, FoldedCompiler(noisy_backend.target), (1, 2, 3), "gates_at_random", seed=1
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


def test_zne_reduces_bias_at_high_shot_counts_and_spends_the_budget(noisy_backend):
    qc = ghz(4)
    obs = SparsePauliOp("ZZZZ")
    ro = Stack(Readout()).execute(noisy_backend, qc, obs, shots=400_000)
    both = Stack(Readout(), ZNE(extrapolation=2)).execute(noisy_backend, qc, obs, shots=400_000)
    assert abs(both.value[0] - 1.0) < 0.015  # 3.5 sigma of its std error 0.0043
    assert abs(both.value[0] - 1.0) < abs(ro.value[0] - 1.0)
    assert both.circuits == 3 and both.shots == 400_000  # the budget is split, not tripled
    assert set(both.stages) == {"raw", "readout", "zne"}
    assert both.scaled_values.shape == (1, 3) and both.zne_order.tolist() == [2]
    assert both.scaled_values[0, 0] > both.scaled_values[0, 2]  # more folds, more noise


def test_zne_at_500_shots_pays_in_variance(noisy_backend):
    """At 500 shots the extrapolation's variance exceeds the bias it removes (README table)."""
    from qnm_hw.calibration.mitigation import ghz_circuit

    qc = ghz_circuit(4)  # with a phase parameter: 16 independent parameter sets, one job
    obs = SparsePauliOp("ZZZZ")
    vals = np.zeros((16, 1))
    ro = Stack(Readout()).execute(noisy_backend, qc, obs, vals, shots=500)
    zne = Stack(Readout(), ZNE(extrapolation=2)).execute(noisy_backend, qc, obs, vals, shots=500)
    assert np.all(zne.variance > 5 * ro.variance)
    rmse = lambda r: np.sqrt(np.mean((r.value - 1.0) ** 2))  # noqa: E731
    assert rmse(zne) > rmse(ro)
