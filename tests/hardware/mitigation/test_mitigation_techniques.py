"""Techniques as objects: M3 against the tensored inverse, stacks, the distribution route."""

import numpy as np
import pytest
from qiskit import QuantumCircuit
from qiskit.quantum_info import SparsePauliOp

from qnm_hw.core.errors import ValidationError
from qnm_hw.hardware.mitigation import M3, ZNE, Readout, ReadoutMitigator, Stack, as_stack

CONFS = [
    np.array([[0.95, 0.08], [0.05, 0.92]]),
    np.array([[0.90, 0.15], [0.10, 0.85]]),
    np.array([[0.97, 0.04], [0.03, 0.96]]),
]


def ghz(n):
    qc = QuantumCircuit(n)
    qc.h(0)
    for i in range(n - 1):
        qc.cx(i, i + 1)
    return qc


def test_m3_equals_the_tensored_inverse_when_every_outcome_is_observed():
    pytest.importorskip("mthree")
    from qnm_hw.hardware.mitigation.m3 import M3Correction

    rng = np.random.default_rng(0)
    p_true = rng.dirichlet(np.ones(8), size=2)
    noisy = ReadoutMitigator(CONFS).noisy(p_true)
    # Physical qubits 4, 1, 2 carry bits 0, 1, 2: M3 must pick each bit's own matrix.
    table = [np.eye(2)] * 6
    table[4], table[1], table[2] = CONFS
    m3 = M3Correction(table, [4, 1, 2]).quasi_probabilities(noisy)
    tensored = ReadoutMitigator(CONFS).quasi_probabilities(noisy)
    np.testing.assert_allclose(m3, tensored, atol=1e-5)
    np.testing.assert_allclose(m3, p_true, atol=1e-5)


def test_stacks_compose_and_refuse_what_does_not():
    s = as_stack("readout+zne")
    assert s.names == ("readout", "zne") and s.name == "readout+zne"
    assert Stack(ZNE(), Readout()).names == ("readout", "zne")  # correct first, then scale
    assert as_stack(()).name == "raw" and as_stack(Readout()).names == ("readout",)
    with pytest.raises(ValidationError, match="at most one"):
        Stack(Readout(), M3())
    with pytest.raises(ValidationError, match="unknown mitigation"):
        as_stack(("pec",))
    with pytest.raises(ValidationError, match="twice"):
        as_stack(("zne", "zne"))


def test_raw_distribution_route_is_the_sampled_frequencies(sv_backend):
    qc = ghz(3)
    res = Stack().execute_distribution(sv_backend, qc, shots=1000)
    assert res.shots == 1000 and res.circuits == 1
    np.testing.assert_allclose(res.probabilities, res.counts / 1000)
    assert set(np.flatnonzero(res.counts[0])) == {0, 7}


@pytest.mark.parametrize("technique", [Readout(), M3(), Stack(Readout(), ZNE())])
def test_mitigated_distributions_are_closer_to_the_truth(noisy_backend, technique):
    if "m3" in Stack(technique).names:
        pytest.importorskip("mthree")
    qc = ghz(4)
    exact = np.zeros(16)
    exact[[0, 15]] = 0.5
    vals = np.zeros((4, 0))
    raw = Stack().execute_distribution(noisy_backend, qc, vals, shots=20_000)
    mit = Stack(technique).execute_distribution(noisy_backend, qc, vals, shots=20_000)
    tvd = lambda p: 0.5 * np.abs(p - exact).sum(axis=1).mean()  # noqa: E731
    assert tvd(mit.probabilities) < tvd(raw.probabilities) - 0.01
    np.testing.assert_allclose(mit.probabilities.sum(axis=1), 1.0)
    assert np.all(mit.probabilities >= 0) and mit.shots == 4 * 20_000


def test_m3_expectation_matches_readout_on_the_same_model(noisy_backend):
    pytest.importorskip("mthree")
    qc = ghz(4)
    obs = SparsePauliOp("ZZZZ")
    vals = np.zeros((6, 0))
    ro = Stack(Readout()).execute(noisy_backend, qc, obs, vals, shots=4000)
    m3 = Stack(M3()).execute(noisy_backend, qc, obs, vals, shots=4000)
    assert abs(m3.value.mean() - ro.value.mean()) < 0.03
    assert m3.value.mean() > m3.raw.mean() + 0.05  # both undo the readout bias
