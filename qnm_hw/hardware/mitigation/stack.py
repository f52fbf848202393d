"""Stacked mitigation of expectation values: ``zne(readout(executor))``, as mitiq composes.

:func:`estimate_expectation` runs every circuit it needs (measurement groups x parameter sets x
scale factors) as **one** backend job, then post-processes the counts:

1. per measured distribution, optionally readout-mitigate it (:class:`ReadoutMitigator`):
   readout errors are not scaled by folding, so they are removed first, per scaled circuit;
2. optionally extrapolate the per-scale values to zero noise (:mod:`.zne`).

It reports the raw value (no mitigation, scale 1, from the same counts), each stage's value, a
variance estimate for every value, and the circuits and shots spent, so that a caller (or the
calibration job) can choose a technique for its shot budget.

Variance (analytic, per parameter set): an estimate ``c . p`` from ``shots`` samples of ``p`` has
variance ``(p . c^2 - (p . c)^2) / shots``; readout mitigation is the linear map ``M^{-1}``, so its
estimate ``c . M^{-1} p = (M^{-T} c) . p`` has the same form with ``c' = M^{-T} c`` (the projection
onto the simplex is ignored: it only shrinks the estimate); ZNE is linear in the scaled values
(``sum_j w_j E_j``), so its variance is ``sum_j w_j^2 Var(E_j)``; measurement groups are
independent, so their variances add.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from qiskit.quantum_info import SparsePauliOp

from qnm_hw.hardware.mitigation.readout import ReadoutMitigator
from qnm_hw.hardware.mitigation.zne import (
    FoldedCompiler,
    ZNEConfig,
    extrapolate,
    extrapolation_weights,
    folded_circuits,
)
from qnm_hw.hardware.quantum.observables import (
    basis_circuit,
    measurement_groups,
    strip_measurements,
)

if TYPE_CHECKING:
    from qnm_hw.hardware.quantum.backend import QuantumBackend
    from qnm_hw.hardware.quantum.preprocess import Task


@dataclass(frozen=True)
class ExpectationResult:
    """Expectation values over a batch of parameter sets.

    Attributes:
        value: ``[B]`` the final value (after every requested technique; raw if none).
        variance: ``[B]`` variance estimate of ``value``.
        raw: ``[B]`` unmitigated value (scale factor 1, no readout correction).
        raw_variance: ``[B]`` its variance.
        stages: Values after each stage, e.g. ``{"raw", "readout", "zne"}``.
        stage_variances: Variances of the same.
        mitigation: The techniques applied, in order.
        circuits: Circuit executions spent (groups x parameter sets x scale factors).
        shots: Total shots spent.
        scale_factors: ZNE scale factors (empty without ZNE).
        scaled_values: ``[B, S]`` values at each scale factor (ZNE only).
    """

    value: np.ndarray
    variance: np.ndarray
    raw: np.ndarray
    raw_variance: np.ndarray
    stages: dict[str, np.ndarray]
    stage_variances: dict[str, np.ndarray]
    mitigation: tuple[str, ...]
    circuits: int
    shots: int
    scale_factors: tuple[float, ...] = ()
    scaled_values: np.ndarray | None = field(default=None)

    @property
    def std_error(self) -> np.ndarray:
        """``sqrt(variance)``."""
        return np.sqrt(self.variance)

    def __float__(self) -> float:
        if self.value.shape != (1,):
            raise TypeError("a batched ExpectationResult has no single float value; use .value")
        return float(self.value[0])


def _estimate(p: np.ndarray, c: np.ndarray, shots: int) -> tuple[np.ndarray, np.ndarray]:
    mean = p @ c
    return mean, np.maximum(p @ (c * c) - mean**2, 0.0) / shots


def estimate_expectation(
    backend: QuantumBackend,
    task: Task,
    observable: SparsePauliOp | np.ndarray,
    mitigation: tuple[str, ...],
) -> ExpectationResult:
    """Run and mitigate; see the module docstring. Inputs are already validated."""
    shots = int(task.shots)  # type: ignore[arg-type]
    body = strip_measurements(task.circuit)
    groups = measurement_groups(observable, body.num_qubits)
    compiled = [backend.compile(basis_circuit(body, g.basis)) for g in groups]
    use_ro = "readout" in mitigation
    use_zne = "zne" in mitigation
    batch = task.batch
    mitigators = [ReadoutMitigator.from_backend(backend, c) if use_ro else None for c in compiled]

    if not use_zne:
        counts = backend.run_compiled(
            [(c.isa, c.isa_values(task.values)) for c in compiled], [shots] * len(compiled)
        )
        raw = np.zeros(batch)
        raw_var = np.zeros(batch)
        ro = np.zeros(batch)
        ro_var = np.zeros(batch)
        for g, cnt, mit in zip(groups, counts, mitigators, strict=True):
            p = cnt / shots
            m, v = _estimate(p, g.diagonal, shots)
            raw += m
            raw_var += v
            if mit is not None:
                ro += mit.apply(p) @ g.diagonal
                ro_var += _estimate(p, mit.transform_diagonal(g.diagonal), shots)[1]
        stages = {"raw": raw}
        stage_var = {"raw": raw_var}
        if use_ro:
            stages["readout"], stage_var["readout"] = ro, ro_var
        last = "readout" if use_ro else "raw"
        n_circ = len(compiled) * batch
        return ExpectationResult(
            stages[last],
            stage_var[last],
            raw,
            raw_var,
            stages,
            stage_var,
            mitigation,
            n_circ,
            n_circ * shots,
        )

    opts = backend.options
    config = ZNEConfig(
        tuple(float(s) for s in opts.zne_scale_factors),
        int(opts.zne_order),
        opts.zne_fold,
        int(opts.seed or 0),
    )
    n_scales = len(config.scale_factors)
    compiler = FoldedCompiler(backend.target)
    items = []
    for gi, c in enumerate(compiled):
        vals = c.isa_values(task.values)
        for b in range(batch):
            bound = c.isa.assign_parameters(vals[b]) if c.isa.num_parameters else c.isa
            seed = config.seed + 104729 * gi + 1009 * b
            items += [(f, np.zeros((1, 0))) for f in folded_circuits(bound, compiler, config, seed)]
    counts = backend.run_compiled(items, [shots] * len(items))
    scaled = np.zeros((batch, n_scales))
    scaled_var = np.zeros((batch, n_scales))
    raw = np.zeros(batch)
    raw_var = np.zeros(batch)
    ro1 = np.zeros(batch)
    ro1_var = np.zeros(batch)
    k = 0
    for g, mit in zip(groups, mitigators, strict=True):
        for b in range(batch):
            for j in range(n_scales):
                p = counts[k][0] / shots
                k += 1
                m, v = _estimate(p[None, :], g.diagonal, shots)
                if j == 0:
                    raw[b] += m[0]
                    raw_var[b] += v[0]
                if mit is not None:
                    m = mit.apply(p) @ g.diagonal
                    v = _estimate(p[None, :], mit.transform_diagonal(g.diagonal), shots)[1]
                    if j == 0:
                        ro1[b] += m[0]
                        ro1_var[b] += v[0]
                scaled[b, j] += m[0]
                scaled_var[b, j] += v[0]
    weights = extrapolation_weights(config.scale_factors, config.order)
    zne_val = extrapolate(config.scale_factors, scaled, config.order)
    zne_var = scaled_var @ (weights**2)
    stages = {"raw": raw}
    stage_var = {"raw": raw_var}
    if use_ro:
        stages["readout"], stage_var["readout"] = ro1, ro1_var
    stages["zne"], stage_var["zne"] = zne_val, zne_var
    n_circ = len(items)
    return ExpectationResult(
        zne_val,
        zne_var,
        raw,
        raw_var,
        stages,
        stage_var,
        mitigation,
        n_circ,
        n_circ * shots,
        config.scale_factors,
        scaled,
    )
