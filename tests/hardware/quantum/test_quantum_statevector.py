import numpy as np
import pytest
import torch
from qiskit.quantum_info import Statevector

from qnm_hw.hardware.quantum.ansatz import project_cost, qaoa_ansatz, term_signs, vqc_ansatz
from qnm_hw.hardware.quantum.statevector import BatchedStatevector


@pytest.mark.parametrize("make", [qaoa_ansatz, vqc_ansatz])
def test_engine_matches_aer_statevector_to_1e9(make, sv_backend):
    ansatz = make()
    engine = BatchedStatevector(ansatz)
    angles = np.random.default_rng(1).uniform(-np.pi, np.pi, (12, ansatz.num_angles))
    aer = sv_backend.probabilities(ansatz.template, angles)
    assert aer.shape == (12, 64)
    np.testing.assert_allclose(engine.probabilities(angles), aer, atol=1e-9, rtol=0)
    torch_p = engine.probabilities_torch(torch.from_numpy(angles)).numpy()
    np.testing.assert_allclose(torch_p, aer, atol=1e-9, rtol=0)


def test_qaoa_at_zero_angles_is_uniform_plus_state():
    engine = BatchedStatevector(qaoa_ansatz())
    p = engine.probabilities(np.zeros((3, engine.ansatz.num_angles)))
    np.testing.assert_allclose(p, 1 / 64, atol=1e-15)


def test_one_layer_qaoa_matches_the_analytic_single_qubit_answer():
    ansatz = qaoa_ansatz(n=2, p=1)  # angles: z0, z1, zz01, rx0, rx1
    engine = BatchedStatevector(ansatz)
    g = 0.7
    a = np.array([[g, 0, 0, np.pi / 2, 0]])
    # Qubit 0: RX(pi/2) RZ(g) |+>; qubit 1 stays |+>.  P(q0 = 1) = (1 - sin(g)) / 2 analytically.
    p = engine.probabilities(a)[0]
    p_q0_1 = p[1] + p[3]
    assert p_q0_1 == pytest.approx((1 - np.sin(g)) / 2, abs=1e-12)
    np.testing.assert_allclose([p[0] + p[1], p[2] + p[3]], [0.5, 0.5], atol=1e-12)


def test_small_qaoa_matches_qiskit_exact_statevector():
    ansatz = qaoa_ansatz(n=3, p=2)
    engine = BatchedStatevector(ansatz)
    a = np.random.default_rng(3).uniform(-2, 2, (4, ansatz.num_angles))
    ref = np.stack([Statevector(ansatz.template.assign_parameters(x)).probabilities() for x in a])
    np.testing.assert_allclose(engine.probabilities(a), ref, atol=1e-12)


def test_cost_projection_is_exact_for_linear_and_nn_costs():
    rng = np.random.default_rng(0)
    coeff = rng.normal(size=(2, 11))
    cost = coeff @ term_signs(6)  # already in the span: projection recovers it (standardised)
    got = project_cost(cost, 6)
    std = cost.std(axis=1, keepdims=True)
    np.testing.assert_allclose(got, coeff / std, atol=1e-12)


def test_angles_are_linear_in_theta_with_the_documented_24_parameters():
    q = qaoa_ansatz()
    assert (q.num_params, q.num_angles) == (24, 34)
    assert (vqc_ansatz().num_params, vqc_ansatz().num_angles) == (24, 12)
    feats = np.random.default_rng(0).normal(size=(2, q.num_features))
    theta = np.random.default_rng(1).normal(size=(2, 24))
    a = q.angles(theta, feats)
    # Layer 1: cost angle t = 2 * gamma_{1,t} * c_t; mixer angle = 2 * beta_1 on all 6 qubits.
    np.testing.assert_allclose(a[:, :11], 2 * theta[:, :11] * feats)
    np.testing.assert_allclose(a[:, 11:17], 2 * theta[:, 11:12] * np.ones((1, 6)))
