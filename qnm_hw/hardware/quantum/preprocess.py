"""Input validation for quantum backends, done before any circuit is compiled or run.

As in PennyLane's ``preprocess`` and Qiskit's PUB coercion, every public entry point of a
:class:`~qnm_hw.hardware.quantum.backend.QuantumBackend` turns its arguments into one checked unit
(:class:`Task`) first, so a bad shape, a NaN or a wrong qubit count fails with a message that
says the fix, and no compute has been spent.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from qiskit import QuantumCircuit
from qiskit.quantum_info import SparsePauliOp

from qnm_hw.core.errors import ValidationError


@dataclass(frozen=True)
class Task:
    """One checked unit of work: a circuit and a ``[batch, n_params]`` array of values.

    Attributes:
        circuit: The logical circuit as given.
        values: float64 ``[batch, n_params]`` (``[1, 0]`` for a circuit without parameters).
        shots: Shots per parameter set, or ``None`` for exact probabilities.
    """

    circuit: QuantumCircuit
    values: np.ndarray
    shots: int | None

    @property
    def batch(self) -> int:
        """Number of parameter sets."""
        return int(self.values.shape[0])


def check_shots(shots: object, *, what: str = "shots") -> int:
    """A positive integer number of shots (bools and floats with a fraction are refused)."""
    if isinstance(shots, bool) or not isinstance(shots, numbers.Integral):
        if isinstance(shots, float) and shots.is_integer():
            shots = int(shots)
        else:
            raise ValidationError(f"{what} must be a positive integer, got {shots!r}")
    if shots <= 0:
        raise ValidationError(f"{what} must be a positive integer, got {shots}; use e.g. 500")
    return int(shots)


def check_circuit(circuit: object, max_qubits: int) -> QuantumCircuit:
    """A ``QuantumCircuit`` that fits the backend's Target."""
    if not isinstance(circuit, QuantumCircuit):
        raise ValidationError(
            f"expected a qiskit QuantumCircuit, got {type(circuit).__name__}; build the circuit "
            "with qiskit.QuantumCircuit"
        )
    if circuit.num_qubits == 0:
        raise ValidationError("the circuit has no qubits")
    if circuit.num_qubits > max_qubits:
        raise ValidationError(
            f"circuit {circuit.name!r} has {circuit.num_qubits} qubits but the backend's Target "
            f"has {max_qubits}; use a smaller circuit or a larger device"
        )
    return circuit


def check_values(circuit: QuantumCircuit, parameter_values: object) -> np.ndarray:
    """Coerce parameter values to float64 ``[batch, n_params]``, in ``circuit.parameters`` order."""
    n_params = circuit.num_parameters
    if parameter_values is None:
        if n_params:
            raise ValidationError(
                f"circuit {circuit.name!r} has {n_params} parameters but no parameter_values "
                f"were given; pass an array of shape [batch, {n_params}]"
            )
        return np.zeros((1, 0))
    try:
        vals = np.asarray(parameter_values, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValidationError(
            f"parameter_values must be a numeric array of shape [batch, {n_params}]"
        ) from None
    if vals.ndim == 1:
        vals = vals[None, :]
    if vals.ndim != 2 or vals.shape[1] != n_params:
        raise ValidationError(
            f"parameter_values have shape {list(np.shape(parameter_values))} but circuit "
            f"{circuit.name!r} has {n_params} parameters; pass shape [batch, {n_params}]"
        )
    if vals.shape[0] == 0:
        raise ValidationError("parameter_values is empty: pass at least one parameter set")
    if not np.all(np.isfinite(vals)):
        row, col = np.argwhere(~np.isfinite(vals))[0]
        raise ValidationError(
            f"parameter_values[{row}, {col}] is {vals[row, col]} (parameter "
            f"{circuit.parameters[col].name}); all values must be finite"
        )
    return vals


def check_task(circuit: object, parameter_values: object, shots: object, max_qubits: int) -> Task:
    """Validate one (circuit, values, shots) unit; ``shots=None`` means exact."""
    qc = check_circuit(circuit, max_qubits)
    vals = check_values(qc, parameter_values)
    return Task(qc, vals, None if shots is None else check_shots(shots))


def coerce_pubs(pubs: Sequence[object], default_shots: int | None, max_qubits: int) -> list[Task]:
    """Coerce Sampler-style PUBs, as in Qiskit Primitives V2.

    Each PUB is ``circuit``, ``(circuit,)``, ``(circuit, values)`` or
    ``(circuit, values, shots)``.
    """
    if isinstance(pubs, (QuantumCircuit, tuple)) or not isinstance(pubs, Sequence):
        raise ValidationError(
            "pubs must be a list of circuits or (circuit, values[, shots]) tuples"
        )
    if not pubs:
        raise ValidationError("no PUBs given: pass at least one circuit")
    tasks = []
    for i, pub in enumerate(pubs):
        if isinstance(pub, QuantumCircuit):
            pub = (pub,)
        if not isinstance(pub, tuple) or not 1 <= len(pub) <= 3:
            raise ValidationError(
                f"PUB {i} must be a circuit or a tuple (circuit, values[, shots]), got {pub!r:.60}"
            )
        circuit = pub[0]
        values = pub[1] if len(pub) > 1 else None
        shots = pub[2] if len(pub) > 2 and pub[2] is not None else default_shots
        tasks.append(check_task(circuit, values, shots, max_qubits))
    return tasks


def check_observable(observable: object, num_qubits: int) -> SparsePauliOp | np.ndarray:
    """A Hermitian ``SparsePauliOp`` on the circuit's qubits, or a finite diagonal ``[2^n]``."""
    if isinstance(observable, SparsePauliOp):
        if observable.num_qubits != num_qubits:
            raise ValidationError(
                f"observable acts on {observable.num_qubits} qubits but the circuit has "
                f"{num_qubits}; qubits beyond {num_qubits - 1} are unknown to the circuit "
                "(pad or trim the observable to the circuit's qubits)"
            )
        coeffs = np.asarray(observable.coeffs)
        if not np.all(np.isfinite(coeffs)):
            raise ValidationError("observable has non-finite coefficients")
        if np.any(np.abs(coeffs.imag) > 1e-12):
            raise ValidationError(
                "observable has complex coefficients, so it is not Hermitian; use real ones"
            )
        return observable.simplify()
    try:
        diag = np.asarray(observable, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValidationError(
            "observable must be a SparsePauliOp or a real diagonal cost vector of length 2^n"
        ) from None
    if diag.ndim != 1 or diag.shape[0] != 2**num_qubits:
        raise ValidationError(
            f"a diagonal observable must have length 2^{num_qubits} = {2**num_qubits} for this "
            f"circuit, got shape {list(diag.shape)}"
        )
    if not np.all(np.isfinite(diag)):
        raise ValidationError("diagonal observable has non-finite entries")
    return diag
