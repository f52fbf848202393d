"""What the quantum calibration jobs share: the qubits they measure, ISA circuits, one run call.

Every job builds its circuits directly on the device's physical qubits (ISA circuits: only the
Target's own instructions, so nothing is optimised away) and runs them through the backend seam
(:meth:`QuantumBackend.run_compiled`, one job per call), so the same code calibrates Aer, a fake
device in IBM Runtime's local testing mode, or a real device.

Every job measures the **qubits in use** (:func:`qubits_in_use`): the ``qubits`` setting, else
every qubit of a device of at most :data:`ALL_QUBITS_UP_TO` qubits, else the physical qubits
the backend's noise-adaptive layout gives a ``width``-qubit line (the planner's 6 by default).
Circuits stay ISA circuits on the whole device but measure only those qubits: measuring all of
FakeTorino's 133 made the outcome space 2^133 (Aer asked for 2^64 MB).
"""

from __future__ import annotations

import numpy as np
from qiskit import QuantumCircuit

from qnm_hw.core.errors import ConfigError
from qnm_hw.hardware.quantum.backend import QuantumBackend

#: Devices up to this size are calibrated on every qubit; larger ones on the qubits in use.
ALL_QUBITS_UP_TO = 16


def qubits_in_use(
    backend: QuantumBackend, qubits: list[int] | None = None, width: int = 6
) -> list[int]:
    """The physical qubits a job measures (module docstring).

    Args:
        backend: The device.
        qubits: The job's ``qubits`` setting (None: chosen as the module docstring says).
        width: The line the noise-adaptive layout places on a large device.
    """
    n = backend.truth.num_qubits
    if qubits is not None:
        chosen = [int(q) for q in qubits]
        if not chosen or len(set(chosen)) != len(chosen) or any(not 0 <= q < n for q in chosen):
            raise ConfigError(f"qubits {qubits} must be distinct qubit indices in 0..{n - 1}")
        return chosen
    if n <= ALL_QUBITS_UP_TO:
        return list(range(n))
    line = QuantumCircuit(width)
    for i in range(width - 1):
        line.cx(i, i + 1)
    return sorted(backend.compile(line).measured_qubits)


def edges_among(backend: QuantumBackend, qubits: list[int]) -> list[tuple[int, int]]:
    """The device's coupling edges between ``qubits`` (refused on an ideal simulator)."""
    if backend.truth.ideal or backend.target.build_coupling_map() is None:
        raise ConfigError(
            "the device has no coupling map (an ideal simulator): nothing to calibrate"
        )
    inside = set(qubits)
    return [e for e in backend.truth.edges() if e[0] in inside and e[1] in inside]


def run_isa(backend: QuantumBackend, circuits: list[QuantumCircuit], shots: int) -> list:
    """Run ISA circuits without parameters, ``shots`` each: their outcome counts, in order."""
    items = [(c, np.zeros((1, 0))) for c in circuits]
    return [c[0] for c in backend.run_compiled(items, [shots] * len(items))]


def measure_circuit(n: int, qubits: list[int], prepared: list[int]) -> QuantumCircuit:
    """Prepare ``qubits`` in the bits ``prepared`` (X where 1) and measure them, on ``n``."""
    qc = QuantumCircuit(n, len(qubits))
    for q, bit in zip(qubits, prepared, strict=True):
        if bit:
            qc.x(q)
    for i, q in enumerate(qubits):
        qc.measure(q, i)
    return qc
