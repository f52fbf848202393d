"""Zero-noise extrapolation: mitiq gate folding, then level-0 compile on the fixed layout.

The circuit is first compiled normally (optimisation level 3, noise-adaptive layout). Each bound
ISA circuit is then folded by mitiq (``fold_gates_at_random``, seeded, or ``fold_global``) at the
scale factors, and the folded circuit is compiled again at **optimisation level 0 with the
trivial layout** on the same Target: it already sits on the chosen physical qubits, so only
basis translation runs (level >= 1 would cancel ``G G^dagger G`` back to ``G`` and ZNE would
silently do nothing). Values at the scale factors are fitted with a polynomial of ``order`` and
extrapolated to 0 (mitiq's ``PolyFactory.extrapolate``; with ``order = len(scales) - 1`` that
is Richardson extrapolation).

The estimator is linear in the scaled values, ``E_0 = sum_j w_j E_j``, so its variance is
``sum_j w_j^2 Var(E_j)``: with scales (1, 2, 3) and order 2, ``w = (3, -3, 1)`` and the variance is
19 times that of one run, which is why ZNE at 500 shots can be worse than no mitigation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from qiskit import ClassicalRegister, QuantumCircuit
from qiskit.transpiler import Target, generate_preset_pass_manager

from qnm_hw.core.errors import ValidationError


@dataclass(frozen=True)
class ZNEConfig:
    """ZNE settings.

    Attributes:
        scale_factors: Noise scale factors (>= 1, distinct).
        order: Polynomial order of the fit (< number of scale factors).
        fold: ``gates_at_random`` (seeded) or ``global``.
        seed: Seed of the random folding.
    """

    scale_factors: tuple[float, ...] = (1.0, 2.0, 3.0)
    order: int = 2
    fold: str = "gates_at_random"
    seed: int = 0


def extrapolation_weights(scale_factors: Sequence[float], order: int) -> np.ndarray:
    """``w`` with ``E_0 = w . E`` for the least-squares polynomial fit evaluated at 0."""
    s = np.asarray(scale_factors, dtype=np.float64)
    if order >= len(s):
        raise ValidationError(f"ZNE order {order} needs more than {order} scale factors")
    vander = s[:, None] ** np.arange(order + 1)[None, :]
    return np.linalg.pinv(vander)[0]


def extrapolate(scale_factors: Sequence[float], values: np.ndarray, order: int) -> np.ndarray:
    """Zero-noise values ``[B]`` from ``values [B, S]`` (mitiq's ``PolyFactory.extrapolate``)."""
    from mitiq.zne.inference import PolyFactory  # mitiq imports Cirq (~2 s); only ZNE needs it

    vals = np.atleast_2d(np.asarray(values, dtype=np.float64))
    return np.array(
        [PolyFactory.extrapolate(list(scale_factors), list(row), order=order) for row in vals]
    )


def split_measurements(isa: QuantumCircuit) -> tuple[QuantumCircuit, list[int]]:
    """The ISA circuit without its final measurements, and the qubit measured into each bit."""
    measured = [-1] * isa.num_clbits
    for inst in isa.data:
        if inst.operation.name == "measure":
            measured[isa.find_bit(inst.clbits[0]).index] = isa.find_bit(inst.qubits[0]).index
    body = isa.remove_final_measurements(inplace=False)
    return body, measured


def fold(body: QuantumCircuit, scale: float, method: str, seed: int) -> QuantumCircuit:
    """Fold a measurement-free circuit by ``scale`` with mitiq (returns a Qiskit circuit)."""
    # mitiq imports Cirq (~2 s); only ZNE needs it.
    from mitiq.zne.scaling import fold_gates_at_random, fold_global

    if method == "gates_at_random":
        return fold_gates_at_random(body, scale, seed=seed)
    if method == "global":
        return fold_global(body, scale)
    raise ValidationError(f"unknown ZNE folding {method!r}; use 'gates_at_random' or 'global'")


class FoldedCompiler:
    """Compiles folded circuits at level 0 on a fixed (trivial: already physical) layout."""

    def __init__(self, target: Target) -> None:
        self.target = target
        self._pm = generate_preset_pass_manager(
            optimization_level=0,
            target=target,
            initial_layout=list(range(target.num_qubits)),
        )

    def compile(self, folded: QuantumCircuit, measured: Sequence[int]) -> QuantumCircuit:
        """Add the measurements back on the same physical qubits and translate to the basis."""
        out = folded.copy()
        if out.num_qubits != self.target.num_qubits:
            raise ValidationError(
                f"folded circuit has {out.num_qubits} qubits, the Target {self.target.num_qubits}"
            )
        creg = ClassicalRegister(len(measured), "meas")
        out.add_register(creg)
        for bit, q in enumerate(measured):
            out.measure(q, creg[bit])
        return self._pm.run(out)


def folded_circuits(
    isa: QuantumCircuit, compiler: FoldedCompiler, config: ZNEConfig, seed: int
) -> list[QuantumCircuit]:
    """The bound ISA circuit at every scale factor, folded and recompiled (one per scale)."""
    body, measured = split_measurements(isa)
    if any(q < 0 for q in measured):
        raise ValidationError("ZNE needs every classical bit measured at the end of the circuit")
    out = []
    for j, scale in enumerate(config.scale_factors):
        folded = fold(body, float(scale), config.fold, seed + 7919 * j)
        out.append(compiler.compile(folded, measured))
    return out
