"""Conformance checks every backend implementation must pass.

As Nengo runs one test suite on every simulator and PettingZoo ships ``parallel_api_test``::

    from qnm_hw.testing.conformance import check_quantum_backend, check_neuromorphic_backend
    check_quantum_backend("my-device")            # raises AssertionError naming the failure
    check_neuromorphic_backend("my-chip", exact=False)

Quantum: Qiskit bit order (qubit 0 rightmost), batch shapes, counts that sum to the shots,
known-answer distributions (exact backends to 1e-9, sampled ones within 5 sigma on ideal
simulators and by the dominant outcome on noisy ones), and validation before any compute.
Neuromorphic: decision shapes and types, argmax decoding, agreement with the torch-lif
reference (spike counts equal on exact simulators, argmax agreement above a floor on
discretised ones), the inhibitory guard silencing an unsafe action, and weight updates.
"""

from __future__ import annotations

import math

import numpy as np
from qiskit import QuantumCircuit
from qiskit.circuit import Parameter

from qnm_hw.agent.guard import default_guard
from qnm_hw.core.errors import ValidationError
from qnm_hw.env.layout import ACTIONS, OBS_DIM, OBS_LAYOUT
from qnm_hw.hardware import neuromorphic, quantum
from qnm_hw.hardware.neuromorphic import NetworkSpec


def _q_backend(backend):
    if isinstance(backend, str):
        return quantum.load_backend(backend)
    return backend


def check_quantum_backend(backend, *, shots: int = 2000, noisy: bool | None = None) -> None:
    """Run the quantum conformance checks on a backend (instance, profile name or path).

    Args:
        backend: A :class:`~qnm_hw.hardware.quantum.backend.QuantumBackend` or a profile.
        shots: Shots for the sampled checks.
        noisy: Whether outcomes may deviate beyond shot noise (default: from the profile's
            ``device`` option: anything but "none" is noisy).
    """
    b = _q_backend(backend)
    if noisy is None:
        noisy = getattr(b.options, "device", "none") not in (None, "none")
    # Bit order: X on qubit 0 of 3 reads "001".
    qc = QuantumCircuit(3)
    qc.x(0)
    (counts,) = b.sample(qc, shots=shots)
    assert sum(counts.values()) == shots, "counts must sum to the shots"
    assert all(len(k) == 3 and set(k) <= {"0", "1"} for k in counts), "bitstrings of 3 bits"
    assert max(counts, key=counts.get) == "001", f"qubit 0 must be the rightmost bit: {counts}"
    # A batch of parameter sets in one call: RY(theta) on qubit 0.
    theta = Parameter("t")
    ry = QuantumCircuit(1)
    ry.ry(theta, 0)
    values = np.array([[0.0], [math.pi], [math.pi / 2]])
    batch = b.sample(ry, values, shots=shots)
    assert len(batch) == 3, "one counts dict per parameter set"
    p1 = [c.get("1", 0) / shots for c in batch]
    tol = 0.15 if noisy else 5 * math.sqrt(0.25 / shots)
    for got, want in zip(p1, (0.0, 1.0, 0.5), strict=True):
        assert abs(got - want) <= tol + 1e-12, f"RY batch: P(1) {p1}, expected (0, 1, 0.5)"
    if b.exact:
        probs = b.probabilities(ry, values)
        np.testing.assert_allclose(probs.sum(axis=1), 1.0, atol=1e-9)
        # Exact: the ideal distribution to 1e-9; noisy-exact (density matrix): close to it.
        np.testing.assert_allclose(
            probs, [[1, 0], [0, 1], [0.5, 0.5]], atol=0.15 if noisy else 1e-9
        )
    else:
        try:
            b.probabilities(ry, values)
        except ValidationError:
            pass  # the documented refusal of a sampling-only backend
        else:
            raise AssertionError("a backend without exact probabilities must refuse, clearly")
    # Validation happens before compute, with our error type.
    for bad_values, bad_shots in (
        (np.array([[np.nan]]), shots),
        (np.zeros((2, 2)), shots),
        (values, 0),
    ):
        try:
            b.sample(ry, bad_values, shots=bad_shots)
        except ValidationError:
            continue
        raise AssertionError(f"bad input accepted: values {bad_values.shape}, shots {bad_shots}")


def check_neuromorphic_backend(
    backend, *, exact: bool = True, min_agreement: float = 0.5, n_agents: int = 8
) -> None:
    """Run the neuromorphic conformance checks on a backend (instance or profile).

    Args:
        backend: A :class:`~qnm_hw.hardware.neuromorphic.backend.NeuromorphicBackend` or a profile.
        exact: The backend simulates Nengo's LIF exactly (spike counts must equal torch-lif's).
        min_agreement: For a discretising backend, the least argmax agreement with torch-lif.
        n_agents: Agents in the built network.
    """
    b = neuromorphic.load_backend(backend) if isinstance(backend, str) else backend
    rng = np.random.default_rng(0)
    spec = NetworkSpec.random(OBS_DIM, 32, 9, seed=3)
    x = rng.uniform(0.0, 1.0, (n_agents, OBS_DIM)).astype(np.float32)
    with neuromorphic.load_backend("torch-lif").build(spec, n_agents) as ref_runner:
        ref = ref_runner.decide(x)
    with b.build(spec, n_agents) as runner:
        d = runner.decide(x, raster=True)
        assert d.q_values.shape == (n_agents, 9) and d.spike_counts.shape == (n_agents, 9)
        assert d.actions.shape == (n_agents,) and d.actions.dtype == np.int64
        assert np.array_equal(d.actions, np.argmax(d.q_values, axis=1)), "actions = argmax Q"
        assert d.latency_ms > 0
        assert d.hidden_raster is not None and d.hidden_raster.shape[0] == n_agents
        if exact:
            equal = np.mean(d.spike_counts == ref.spike_counts)
            assert equal >= 0.99, f"spike counts equal to torch-lif in only {equal:.3f}"
        else:
            agree = np.mean(d.actions == ref.actions)
            assert agree >= min_agreement, f"argmax agreement with torch-lif {agree:.2f}"
        # A weight update changes the decisions exactly as a fresh build would.
        flipped = spec.replace(w_out=-spec.w_out, b_out=-spec.b_out + 1.0)
        runner.update_weights(flipped)
        updated = runner.decide(x)
    with b.build(flipped, n_agents) as fresh:
        rebuilt = fresh.decide(x)
    assert np.array_equal(updated.spike_counts, rebuilt.spike_counts), "update_weights differs"
    # The guard silences a move into an adjacent obstacle.
    xp = ACTIONS.index("x+")
    guarded = spec.with_guard(default_guard(OBS_DIM))
    x[:, OBS_LAYOUT["obstacle_proximity"].start] = 0.9
    with b.build(guarded, n_agents) as runner:
        g = runner.decide(x)
    assert not np.any(g.actions == xp) and np.all(g.spike_counts[:, xp] == 0), "guard failed"
