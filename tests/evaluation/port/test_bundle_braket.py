"""The bundle's quantum half needs no qnm-hw code: manifest data + planner.qasm in Braket.

``plan_distribution_from_bundle`` reads only the bundle's files (``manifest.json``'s
``angle_map`` section, ``planner.json``, ``planner.qasm``) and uses only numpy and Amazon
Braket's local simulator; qnm-hw is imported solely to compute the reference it must match.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

braket = pytest.importorskip("braket.default_simulator")
from braket.ir.openqasm import Program  # noqa: E402

from tests.evaluation.port.bundle_reader import (  # noqa: E402
    bundle_angles,
    plan_distribution,
    qiskit_order,
    qnm_hw_reference,
)


def plan_distribution_from_bundle(bundle: Path, agent: int, obs: np.ndarray) -> np.ndarray:
    """pi(z | obs) for one agent from the bundle's files, Braket and numpy only."""
    from braket.default_simulator import StateVectorSimulator

    angles, feasible, spec = bundle_angles(bundle, agent, obs)
    qasm = (bundle / "planner.qasm").read_text()  # verbatim
    inputs = dict(zip(spec["angles"]["qasm_inputs"], map(float, angles), strict=True))
    sim = StateVectorSimulator()
    context = sim.parse_program(Program(source=qasm, inputs=inputs))
    n = context.circuit.num_qubits
    simulation = sim.initialize_simulation(qubit_count=n, shots=0, batch_size=1)
    simulation.evolve(context.circuit.instructions)
    # Braket orders outcomes with qubit 0 as the most significant bit; plans use bit q = qubit q.
    return plan_distribution(qiskit_order(simulation.probabilities, n), feasible, spec)


def test_braket_reproduces_the_plan_distribution_from_the_bundle_alone(exported, trained_run):
    assert "include" not in (exported / "planner.qasm").read_text()  # no stdgates.inc
    observations, exact = qnm_hw_reference(exported, trained_run)
    tvds = []
    for i in range(len(observations)):
        pi = plan_distribution_from_bundle(exported, i, observations[i])
        tvds.append(0.5 * np.abs(pi - exact[i]).sum())
    assert max(tvds) <= 1e-9, tvds
