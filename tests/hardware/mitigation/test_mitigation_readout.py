import numpy as np
import pytest
from qiskit import QuantumCircuit
from qiskit.quantum_info import SparsePauliOp

from qnm_hw.core.errors import ValidationError
from qnm_hw.env.layout import OBS_DIM, OBS_LAYOUT
from qnm_hw.hardware.mitigation import Readout, ReadoutMitigator, Stack, project_to_simplex
from qnm_hw.hardware.record_schema import QuantumDevice
from qnm_hw.hybrid.planner import QAOAPlanner


def test_inverse_undoes_the_tensored_confusion_exactly():
    confs = [np.array([[0.95, 0.1], [0.05, 0.9]]), np.array([[0.8, 0.3], [0.2, 0.7]])]
    mit = ReadoutMitigator.from_confusion(confs)
    p_true = np.array([[0.5, 0.1, 0.0, 0.4]])
    p_obs = mit.noisy(p_true)
    # Known answer: bit 0 uses confs[0], bit 1 confs[1] -> full matrix = kron(M1, M0).
    np.testing.assert_allclose(p_obs[0], np.kron(confs[1], confs[0]) @ p_true[0])
    np.testing.assert_allclose(mit.apply(p_obs), p_true, atol=1e-12)


def test_projection_returns_the_closest_valid_distribution():
    q = np.array([[0.7, 0.5, -0.2, 0.0], [0.25, 0.25, 0.25, 0.25]])
    p = project_to_simplex(q)
    np.testing.assert_allclose(p.sum(1), 1.0)
    assert np.all(p >= 0)
    np.testing.assert_allclose(p[0], [0.6, 0.4, 0.0, 0.0])
    np.testing.assert_allclose(p[1], q[1])


def test_transformed_diagonal_gives_the_same_estimate():
    mit = ReadoutMitigator([np.array([[0.9, 0.2], [0.1, 0.8]])] * 3)
    c = np.arange(8.0)
    p = np.random.default_rng(0).dirichlet(np.ones(8))
    assert mit.quasi_probabilities(p)[0] @ c == pytest.approx(p @ mit.transform_diagonal(c))


@pytest.mark.parametrize(
    "bad, needle",
    [
        ([np.eye(3)], "2x2"),
        ([[[0.5, 0.5], [0.6, 0.5]]], "sum to 1"),
        ([[[0.5, 0.5], [0.5, 0.5]]], "singular"),
        ([], "at least one"),
    ],
)
def test_bad_confusions_are_rejected(bad, needle):
    with pytest.raises(ValidationError, match=needle):
        ReadoutMitigator(bad)


def test_from_record_reads_the_calibration_table():
    rec = QuantumDevice(
        num_qubits=2,
        coupling_map=[[0, 1]],
        readout_confusion=[[[0.9, 0.2], [0.1, 0.8]], [[0.99, 0.01], [0.01, 0.99]]],
    )
    mit = ReadoutMitigator.from_record(rec, [1, 0])
    np.testing.assert_allclose(mit.confusions[0], rec.readout_confusion[1])
    with pytest.raises(ValidationError, match="no readout_confusion for qubit 2"):
        ReadoutMitigator.from_record(rec, [2])


def ghz(n):
    qc = QuantumCircuit(n)
    qc.h(0)
    for i in range(n - 1):
        qc.cx(i, i + 1)
    return qc


def test_readout_mitigation_reduces_ghz_parity_error_on_aer_noisy(noisy_backend):
    res = Stack(Readout()).execute(noisy_backend, ghz(4), SparsePauliOp("ZZZZ"), shots=20000)
    raw_err = abs(res.raw[0] - 1.0)
    mit_err = abs(res.value[0] - 1.0)
    assert raw_err > 0.1  # the device really is noisy
    assert mit_err < 0.5 * raw_err
    assert res.variance[0] > res.raw_variance[0]  # the correction costs variance


def test_readout_mitigation_reduces_qaoa_cost_error_on_aer_noisy(noisy_backend):
    rng = np.random.default_rng(0)
    obs = rng.uniform(0, 0.6, (1, OBS_DIM))
    obs[0, OBS_LAYOUT["target_direction"]] = [0.6, 0.8, 0.0]
    pl = QAOAPlanner(n_agents=1)
    inp = pl.prepare(obs)
    cost = inp.costs[0]
    ideal = pl.engine.probabilities(pl.angles(inp))[0] @ cost  # exact answer
    res = Stack(Readout()).execute(noisy_backend, pl.template, cost, pl.angles(inp), shots=40000)
    assert abs(res.value[0] - ideal) < abs(res.raw[0] - ideal)
