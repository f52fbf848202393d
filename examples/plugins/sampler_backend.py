"""A template quantum backend: Qiskit's reference ``StatevectorSampler`` behind qnm-hw's seam.

Copy it, replace ``_run_counts`` with your device's job call and ``_device_truth`` with its
Target, and run the conformance kit (``examples/plugins/README.md``). A quantum backend
implements two methods; the base class does the rest (validation before compute, compiling
onto the Target, batching, mitigation, shot bookkeeping):

* ``_device_truth()`` -> :class:`~qnm_hw.hardware.quantum.HardwareTruth`: the device's Target,
  readout confusions and whether it is ideal (called once, then cached);
* ``_run_counts(items, shots)``: run ISA circuits, each with a ``[batch, P]`` array of parameter
  values, as one job; return per item int64 counts ``[batch, 2^num_clbits]`` (Qiskit bit
  order: clbit 0 is the lowest bit of the outcome's index).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import numpy as np
from qiskit import QuantumCircuit
from qiskit.primitives import StatevectorSampler
from qiskit.transpiler import Target

from qnm_hw.hardware.quantum import HardwareTruth, QuantumBackend, QuantumOptions


class SamplerOptions(QuantumOptions):
    """Options: the base's (shots, seed, optimization_level, calibration...) and nothing more."""


def ideal_target(num_qubits: int = 8) -> Target:
    """An all-to-all ideal Target in the basis {rz, sx, x, cx} (what the compiler maps onto)."""
    basis = ["rz", "sx", "x", "cx", "measure"]
    return Target.from_configuration(basis_gates=basis, num_qubits=num_qubits)


class SamplerBackend(QuantumBackend):
    """Qiskit's ``StatevectorSampler`` (exact statevector, sampled shots), ideal and noiseless."""

    Options: ClassVar[type[QuantumOptions]] = SamplerOptions

    def _device_truth(self) -> HardwareTruth:
        return HardwareTruth.reported(ideal_target(), None, "statevector-sampler", ideal=True)

    def _run_counts(
        self, items: Sequence[tuple[QuantumCircuit, np.ndarray]], shots: Sequence[int]
    ) -> list[np.ndarray]:
        sampler = StatevectorSampler(seed=self.next_seed())
        pubs = [
            (circ, vals if circ.num_parameters else None, int(n))
            for (circ, vals), n in zip(items, shots, strict=True)
        ]
        results = sampler.run(pubs).result()
        pairs = zip(items, results, strict=True)
        return [_dense(circ, res.join_data()) for (circ, _), res in pairs]


def _dense(circ: QuantumCircuit, bits) -> np.ndarray:
    """Counts ``[batch, 2^num_clbits]`` from a pub's BitArray (shape ``(batch,)`` or ``()``)."""
    locations = list(np.ndindex(bits.shape)) if bits.shape else [None]
    dense = np.zeros((len(locations), 2**circ.num_clbits), dtype=np.int64)
    for row, loc in enumerate(locations):
        for outcome, n in bits.get_int_counts(loc).items():
            dense[row, outcome] = n
    return dense
