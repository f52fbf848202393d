"""Cirq and pytket reproduce the plan distribution from the bundle's files alone.

Each reader takes only ``manifest.json`` (the angle map as data), ``planner.json`` and one of
the bundle's OpenQASM files, and writes the angles into the text as a user would: pytket (which
reads OpenQASM 2 only) and Cirq run ``planner.qasm2``, Cirq also ``planner_stdgates.qasm``.
qnm-hw is imported solely to compute the reference each must match (TVD <= 1e-9).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

cirq = pytest.importorskip("cirq")
pytket_qasm = pytest.importorskip("pytket.qasm")
from cirq.contrib.qasm_import import circuit_from_qasm  # noqa: E402

from tests.evaluation.port.bundle_reader import (  # noqa: E402
    bundle_angles,
    plan_distribution,
    qiskit_order,
    qnm_hw_reference,
)


def _bound_qasm2(bundle: Path, angles: np.ndarray) -> str:
    """planner.qasm2 with the angles written into its one call of the planner gate."""
    text = (bundle / "planner.qasm2").read_text()
    values = ", ".join(repr(float(a)) for a in angles)
    bound, calls = re.subn(r"^planner\([^)]*\)", f"planner({values})", text, flags=re.M)
    assert calls == 1
    return bound


def _bound_stdgates(bundle: Path, angles: np.ndarray, spec: dict) -> str:
    """planner_stdgates.qasm with its inputs replaced by numbers (a_i: the i-th angle)."""
    text = (bundle / "planner_stdgates.qasm").read_text()
    text = re.sub(r"^input float\[64\] \w+;\n", "", text, flags=re.M)
    for i in reversed(range(len(angles))):  # a_12 before a_1
        text = re.sub(rf"\ba_{i}\b", repr(float(angles[i])), text)
    return text


def _cirq_probabilities(qasm: str, n: int) -> np.ndarray:
    circuit = cirq.drop_terminal_measurements(circuit_from_qasm(qasm))
    qubits = sorted(circuit.all_qubits(), key=lambda q: int(str(q.name).split("_")[-1]))
    state = cirq.Simulator(dtype=np.complex128).simulate(circuit, qubit_order=qubits)
    return qiskit_order(np.abs(state.final_state_vector) ** 2, n)


def _pytket_probabilities(qasm: str, n: int) -> np.ndarray:
    circuit = pytket_qasm.circuit_from_qasm_str(qasm)
    state = _without_measures(circuit).get_statevector()  # qubit 0 most significant (ILO-BE)
    return qiskit_order(np.abs(state) ** 2, n)


def _without_measures(circuit):
    from pytket import Circuit, OpType

    out = Circuit(circuit.n_qubits)
    for com in circuit.get_commands():
        if com.op.type != OpType.Measure:
            out.add_gate(com.op, [q.index[0] for q in com.qubits])
    return out


READERS = {
    "cirq-qasm2": lambda b, a, s, n: _cirq_probabilities(_bound_qasm2(b, a), n),
    "cirq-stdgates": lambda b, a, s, n: _cirq_probabilities(_bound_stdgates(b, a, s), n),
    "pytket-qasm2": lambda b, a, s, n: _pytket_probabilities(_bound_qasm2(b, a), n),
}


@pytest.mark.parametrize("reader", sorted(READERS))
def test_the_reader_reproduces_the_plan_distribution_from_the_bundle_alone(
    exported, trained_run, reader
):
    observations, exact = qnm_hw_reference(exported, trained_run)
    n = int(re.search(r"qreg q\[(\d+)\]", (exported / "planner.qasm2").read_text()).group(1))
    tvds = []
    for i in range(len(observations)):
        angles, feasible, spec = bundle_angles(exported, i, observations[i])
        p = READERS[reader](exported, angles, spec, n)
        tvds.append(0.5 * np.abs(plan_distribution(p, feasible, spec) - exact[i]).sum())
    assert max(tvds) <= 1e-9, tvds
