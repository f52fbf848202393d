"""Observables as measurement groups: each group is one basis rotation plus a diagonal.

An expectation value is estimated from counts in one or more measurement bases. A diagonal cost
vector needs the computational basis only; a ``SparsePauliOp`` is split into qubit-wise
commuting groups (``SparsePauliOp.group_commuting(qubit_wise=True)``), each measured after the
rotations that map its X / Y factors to Z, and folded into one diagonal vector over outcomes, so
that an estimate and its variance come from the same counts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from qiskit import QuantumCircuit
from qiskit.quantum_info import SparsePauliOp

from qnm_hw.core.errors import ValidationError
from qnm_hw.hardware.quantum.ansatz import z_signs


@dataclass(frozen=True)
class MeasurementGroup:
    """One measurement setting.

    Attributes:
        basis: Per qubit (index = qubit), ``"Z"``, ``"X"`` or ``"Y"``.
        diagonal: ``[2^n]`` value of the group's observable on each measured outcome.
    """

    basis: tuple[str, ...]
    diagonal: np.ndarray


def measurement_groups(observable: SparsePauliOp | np.ndarray, n: int) -> list[MeasurementGroup]:
    """Split a checked observable into measurement groups (see module docstring)."""
    if not isinstance(observable, SparsePauliOp):
        return [MeasurementGroup(("Z",) * n, np.asarray(observable, dtype=np.float64))]
    signs = z_signs(n)
    groups = []
    for group in observable.group_commuting(qubit_wise=True):
        basis = ["Z"] * n
        diag = np.zeros(2**n)
        for pauli, coeff in zip(group.paulis, group.coeffs, strict=True):
            x, z = np.asarray(pauli.x), np.asarray(pauli.z)
            # (-i)^phase: SparsePauliOp keeps phases in coeffs, so this is 1 after simplify().
            phase = (-1j) ** int(pauli.phase)
            value = np.real(coeff * phase)
            term = np.ones(2**n)
            for q in range(n):
                if x[q] or z[q]:
                    basis[q] = "Y" if (x[q] and z[q]) else ("X" if x[q] else "Z")
                    term = term * signs[q]
            diag += value * term
        groups.append(MeasurementGroup(tuple(basis), diag))
    return groups


def strip_measurements(circuit: QuantumCircuit) -> QuantumCircuit:
    """The circuit without its final measurements; mid-circuit measurements are refused."""
    if not any(inst.operation.name == "measure" for inst in circuit.data):
        return circuit
    stripped = circuit.remove_final_measurements(inplace=False)
    if any(inst.operation.name == "measure" for inst in stripped.data):
        raise ValidationError(
            f"circuit {circuit.name!r} has mid-circuit measurements; an expectation value needs "
            "a circuit whose only measurements are final (or none)"
        )
    return stripped


def basis_circuit(circuit: QuantumCircuit, basis: tuple[str, ...]) -> QuantumCircuit:
    """``circuit`` (no measurements) followed by basis rotations and ``measure_all``."""
    out = circuit.copy()
    for q, b in enumerate(basis):
        if b == "X":
            out.h(q)
        elif b == "Y":
            out.sdg(q)
            out.h(q)
    out.measure_all()
    return out
