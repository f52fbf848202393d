import numpy as np
import pytest
from qiskit import QuantumCircuit
from qiskit.circuit import Parameter
from qiskit.quantum_info import SparsePauliOp

from qnm_hw.hardware.mitigation import Stack


def bell():
    qc = QuantumCircuit(2)
    qc.h(0)
    qc.cx(0, 1)
    return qc


def test_pauli_observables_in_several_bases(sv_backend):
    obs = SparsePauliOp.from_list([("XX", 1.0), ("YY", 2.0), ("ZZ", 0.5), ("IZ", 3.0)])
    res = Stack().execute(sv_backend, bell(), obs, shots=2000)
    # Bell state: <XX> = 1, <YY> = -1, <ZZ> = 1 exactly (every shot agrees); <IZ> = 0 +- noise.
    assert res.value[0] == pytest.approx(1 - 2 + 0.5, abs=3 * 3 / np.sqrt(2000))
    assert res.circuits == 3  # qubit-wise commuting groups: XX | YY | ZZ+IZ
    assert res.shots == 3 * 2000
    assert res.variance[0] == pytest.approx(9 * 1 / 2000, rel=0.2)  # only IZ fluctuates


def test_batched_expectation_and_float_form(sv_backend):
    t = Parameter("t")
    qc = QuantumCircuit(1)
    qc.ry(t, 0)
    vals = np.array([[0.0], [np.pi]])
    res = Stack().execute(sv_backend, qc, SparsePauliOp("Z"), vals, shots=100)
    np.testing.assert_allclose(res.value, [1.0, -1.0])
    assert res.circuits == 2 and res.shots == 200
    assert float(Stack().execute(sv_backend, qc, SparsePauliOp("Z"), [0.0], shots=100)) == 1.0
    assert Stack().execute(sv_backend, qc, np.array([0.0, 1.0]), [np.pi], shots=10).value == 1.0
    with pytest.raises(TypeError, match="batched"):
        float(res)


def test_final_measurements_are_stripped_mid_circuit_refused(sv_backend):
    qc = bell()
    qc.measure_all()
    assert float(Stack().execute(sv_backend, qc, SparsePauliOp("ZZ"), shots=100)) == 1.0
    mid = QuantumCircuit(1, 1)
    mid.measure(0, 0)
    mid.x(0)
    with pytest.raises(ValueError, match="mid-circuit"):
        Stack().execute(sv_backend, mid, SparsePauliOp("Z"), shots=10)
