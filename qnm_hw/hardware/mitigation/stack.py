"""Stacks of techniques and the one route every mitigated estimate takes.

:class:`Stack` holds at most one :class:`~.technique.Corrector` (``Readout`` or ``M3``) and at
most one :class:`~.zne.ZNE`. Expectation values and outcome distributions take the same steps:

1. **compile** the logical circuit(s) once on the backend (one per measurement group for a
   Pauli observable; the circuit itself for a distribution);
2. **plan** the executions: without ZNE one PUB per circuit with the whole batch; with ZNE, per
   parameter set, the folded circuit at every scale factor with its share of the shot budget;
3. **run** them all as **one** backend job (:meth:`QuantumBackend.run_compiled`);
4. **correct** each measured distribution with the corrector (readout errors are not scaled by
   folding, so they are removed first, per scaled circuit);
5. **combine**: expectation values are summed over groups and extrapolated (ZNE chooses its
   order by variance); distributions are extrapolated outcome by outcome, then projected back
   to the probability simplex.

The result reports the raw value (no mitigation, scale 1, from the same counts), each stage's
value, a variance for every value, and the circuits and shots spent, so the calibration job
compares techniques at equal shot budgets.

Variance (analytic, per parameter set): an estimate ``c . p`` from ``n`` samples of ``p`` has
variance ``(p . c^2 - (p . c)^2) / n``; a corrector is (to first order) a linear map, so its
estimate ``c . M^{-1} p = (M^{-T} c) . p`` has the same form with ``c' = M^{-T} c`` (the
simplex projection is ignored: it only shrinks the estimate); ZNE is linear in the scaled values
(``sum_j w_j E_j``), so its variance is ``sum_j w_j^2 Var(E_j)``; groups are independent, so
their variances add.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from qiskit import QuantumCircuit
from qiskit.quantum_info import SparsePauliOp

from qnm_hw.core.errors import ValidationError
from qnm_hw.hardware.mitigation.m3 import M3
from qnm_hw.hardware.mitigation.readout import Readout, project_to_simplex
from qnm_hw.hardware.mitigation.technique import Correction, Corrector, Technique
from qnm_hw.hardware.mitigation.zne import ZNE, FoldedCompiler, folded_circuits
from qnm_hw.hardware.quantum.observables import (
    basis_circuit,
    measurement_groups,
    strip_measurements,
)
from qnm_hw.hardware.quantum.preprocess import check_circuit, check_observable, check_task

if TYPE_CHECKING:
    from qnm_hw.hardware.quantum.backend import CompiledCircuit, QuantumBackend
    from qnm_hw.hardware.quantum.preprocess import Task


@dataclass(frozen=True)
class ExpectationResult:
    """Expectation values over a batch of parameter sets.

    Attributes:
        value: ``[B]`` the final value (after every technique of the stack; raw if none).
        variance: ``[B]`` variance estimate of ``value``.
        raw: ``[B]`` unmitigated value (scale factor 1, no readout correction).
        raw_variance: ``[B]`` its variance.
        stages: Values after each stage, e.g. ``{"raw", "readout", "zne"}``.
        stage_variances: Variances of the same.
        mitigation: The technique names applied, in order.
        circuits: Circuit executions spent (groups x parameter sets x scale factors).
        shots: Total shots spent.
        scale_factors: ZNE scale factors (empty without ZNE).
        scaled_values: ``[B, S]`` (corrected) values at each scale factor (ZNE only).
        zne_order: ``[B]`` the extrapolation order chosen per parameter set (ZNE only).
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
    zne_order: np.ndarray | None = field(default=None)

    @property
    def std_error(self) -> np.ndarray:
        """``sqrt(variance)``."""
        return np.sqrt(self.variance)

    def __float__(self) -> float:
        if self.value.shape != (1,):
            raise TypeError("a batched ExpectationResult has no single float value; use .value")
        return float(self.value[0])


@dataclass(frozen=True)
class DistributionResult:
    """Mitigated outcome distributions over a batch of parameter sets.

    Attributes:
        probabilities: ``[B, 2^m]`` valid distributions (raw frequencies without mitigation).
        counts: ``[B, 2^m]`` the raw counts at scale factor 1.
        circuits: Circuit executions spent.
        shots: Total shots spent.
    """

    probabilities: np.ndarray
    counts: np.ndarray
    circuits: int
    shots: int


@dataclass(frozen=True)
class _Run:
    """One planned execution: which circuit, parameter set and scale it measures."""

    isa: QuantumCircuit
    values: np.ndarray
    shots: int
    circuit: int  # index of the compiled circuit (measurement group)
    row: int | None  # parameter set (None: the whole batch in one PUB)
    scale: int


def _estimate(p: np.ndarray, c: np.ndarray, shots: int | np.ndarray) -> tuple[np.ndarray, ...]:
    mean = p @ c
    return mean, np.maximum(p @ (c * c) - mean**2, 0.0) / shots


class Stack:
    """At most one corrector and at most one ZNE, applied in that order (module docstring).

    Args:
        techniques: Techniques in any order; ``Stack()`` is no mitigation (raw).
    """

    def __init__(self, *techniques: Technique | Stack) -> None:
        flat: list[Technique] = []
        for t in techniques:
            flat.extend(t.techniques if isinstance(t, Stack) else (t,))
        correctors = [t for t in flat if isinstance(t, Corrector)]
        zne = [t for t in flat if isinstance(t, ZNE)]
        if len(correctors) > 1 or len(zne) > 1 or len(flat) != len(correctors) + len(zne):
            raise ValidationError(
                f"a mitigation stack holds at most one readout corrector (readout or m3) and "
                f"one ZNE, got {[t.name for t in flat]}"
            )
        self.corrector: Corrector | None = correctors[0] if correctors else None
        self.zne: ZNE | None = zne[0] if zne else None
        self.techniques: tuple[Technique, ...] = tuple(
            t for t in (self.corrector, self.zne) if t is not None
        )

    @property
    def name(self) -> str:
        """``raw``, or the technique names joined by ``+`` (``readout+zne``)."""
        return "+".join(self.names) or "raw"

    @property
    def names(self) -> tuple[str, ...]:
        """The technique names, in application order."""
        return tuple(t.name for t in self.techniques)

    def __repr__(self) -> str:
        return f"Stack({', '.join(repr(t) for t in self.techniques)})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Stack) and repr(self) == repr(other)

    def __hash__(self) -> int:
        return hash(repr(self))

    # -- the route's steps ----------------------------------------------------------------

    def _plan(
        self, backend: QuantumBackend, compiled: Sequence[CompiledCircuit], task: Task
    ) -> list[_Run]:
        """Step 2: the executions (see module docstring)."""
        budget = int(task.shots)  # type: ignore[arg-type]
        if self.zne is None:
            return [
                _Run(c.isa, c.isa_values(task.values), budget, i, None, 0)
                for i, c in enumerate(compiled)
            ]
        shots = self.zne.shots_per_scale(budget)
        compiler = FoldedCompiler(backend.target)
        seed = backend.next_seed()
        # Whole-gate folds (odd integer scales) and global folds do not depend on the seed:
        # a repeated parameter set reuses its folded circuits instead of folding again.
        deterministic = self.zne.fold == "global" or all(
            f.is_integer() and int(f) % 2 == 1 for f in self.zne.scale_factors
        )
        runs = []
        for i, c in enumerate(compiled):
            vals = c.isa_values(task.values)
            done: dict[bytes, list[QuantumCircuit]] = {}
            for b in range(task.batch):
                key = vals[b].tobytes() if deterministic else str(b).encode()
                if key not in done:
                    bound = c.isa.assign_parameters(vals[b]) if c.isa.num_parameters else c.isa
                    done[key] = folded_circuits(
                        bound, compiler, self.zne.scale_factors, self.zne.fold, seed + 1009 * b
                    )
                runs += [
                    _Run(f, np.zeros((1, 0)), shots[j], i, b, j) for j, f in enumerate(done[key])
                ]
        return runs

    def _corrections(
        self, backend: QuantumBackend, compiled: Sequence[CompiledCircuit]
    ) -> list[Correction | None]:
        if self.corrector is None:
            return [None] * len(compiled)
        return [self.corrector.correction(backend, c.measured_qubits) for c in compiled]

    @staticmethod
    def _run(backend: QuantumBackend, runs: Sequence[_Run]) -> list[np.ndarray]:
        """Step 3: every planned execution as one job; frequencies ``[b, 2^m]`` per run."""
        counts = backend.run_compiled([(r.isa, r.values) for r in runs], [r.shots for r in runs])
        return [np.asarray(c, dtype=np.float64) for c in counts]

    def _scaled(
        self,
        runs: Sequence[_Run],
        counts: Sequence[np.ndarray],
        diagonals: Sequence[np.ndarray],
        corrections: Sequence[Correction | None],
        batch: int,
    ) -> dict[str, np.ndarray]:
        """Step 4: raw (scale 1) and corrected values ``[B, S]`` with variances."""
        n_scales = len(self.zne.scale_factors) if self.zne is not None else 1
        out = {k: np.zeros((batch, n_scales)) for k in ("raw", "raw_var", "val", "var")}
        for run, cnt in zip(runs, counts, strict=True):
            rows = slice(None) if run.row is None else slice(run.row, run.row + 1)
            p = cnt / run.shots
            diag, corr = diagonals[run.circuit], corrections[run.circuit]
            m, v = _estimate(p, diag, run.shots)
            out["raw"][rows, run.scale] += m
            out["raw_var"][rows, run.scale] += v
            if corr is not None:
                m = corr.quasi_probabilities(p) @ diag
                v = _estimate(p, corr.transform_diagonal(diag), run.shots)[1]
            out["val"][rows, run.scale] += m
            out["var"][rows, run.scale] += v
        return out

    def _expectation_result(
        self, scaled: dict[str, np.ndarray], runs: Sequence[_Run]
    ) -> ExpectationResult:
        """Step 5 for expectation values: stages, extrapolation, the result."""
        raw, raw_var = scaled["raw"][:, 0], scaled["raw_var"][:, 0]
        stages, stage_var = {"raw": raw}, {"raw": raw_var}
        value, variance = raw, raw_var
        if self.corrector is not None:
            value, variance = scaled["val"][:, 0], scaled["var"][:, 0]
            stages[self.corrector.name], stage_var[self.corrector.name] = value, variance
        extra: dict[str, object] = {}
        if self.zne is not None:
            value, variance, order = self.zne.combine(scaled["val"], scaled["var"])
            stages["zne"], stage_var["zne"] = value, variance
            extra = {
                "scale_factors": self.zne.scale_factors,
                "scaled_values": scaled["val"],
                "zne_order": order,
            }
        shots = sum(r.shots * r.values.shape[0] for r in runs)
        circuits = sum(r.values.shape[0] for r in runs)
        return ExpectationResult(
            value, variance, raw, raw_var, stages, stage_var, self.names, circuits, shots, **extra
        )

    # -- the verbs ------------------------------------------------------------------------

    def execute(
        self,
        backend: QuantumBackend,
        circuit: QuantumCircuit,
        observable: SparsePauliOp | np.ndarray,
        parameter_values: object = None,
        *,
        shots: int | None = None,
    ) -> ExpectationResult:
        """The mitigated expectation value of ``observable`` (one backend job)."""
        qc = check_circuit(circuit, backend.target.num_qubits)
        budget = backend.default_shots if shots is None else shots
        task = check_task(qc, parameter_values, budget, backend.target.num_qubits)
        obs = check_observable(observable, qc.num_qubits)
        body = strip_measurements(task.circuit)
        groups = measurement_groups(obs, body.num_qubits)
        compiled = [backend.compile(basis_circuit(body, g.basis)) for g in groups]
        corrections = self._corrections(backend, compiled)
        runs = self._plan(backend, compiled, task)
        counts = self._run(backend, runs)
        scaled = self._scaled(runs, counts, [g.diagonal for g in groups], corrections, task.batch)
        return self._expectation_result(scaled, runs)

    def execute_distribution(
        self,
        backend: QuantumBackend,
        circuit: QuantumCircuit,
        parameter_values: object = None,
        *,
        shots: int | None = None,
    ) -> DistributionResult:
        """Mitigated outcome distributions of ``circuit`` (one backend job)."""
        budget = backend.default_shots if shots is None else shots
        task = check_task(circuit, parameter_values, budget, backend.target.num_qubits)
        compiled = [backend.compile(task.circuit)]
        (correction,) = self._corrections(backend, compiled)
        runs = self._plan(backend, compiled, task)
        counts = self._run(backend, runs)
        n_scales = len(self.zne.scale_factors) if self.zne is not None else 1
        dim = 2 ** compiled[0].num_clbits
        probs = np.zeros((task.batch, n_scales, dim))
        raw_counts = np.zeros((task.batch, dim), dtype=np.int64)
        for run, cnt in zip(runs, counts, strict=True):
            rows = slice(None) if run.row is None else slice(run.row, run.row + 1)
            p = cnt / run.shots
            if run.scale == 0:
                raw_counts[rows] = cnt.astype(np.int64)
            probs[rows, run.scale] = p if correction is None else correction.quasi_probabilities(p)
        if self.zne is not None:
            mitigated = self.zne.combine_distributions(probs)
        else:
            mitigated = probs[:, 0]
        if self.techniques:
            mitigated = project_to_simplex(mitigated)
        shots = sum(r.shots * r.values.shape[0] for r in runs)
        circuits = sum(r.values.shape[0] for r in runs)
        return DistributionResult(mitigated, raw_counts, circuits, shots)


def as_stack(mitigation: Stack | Technique | Sequence[str] | str | None) -> Stack:
    """A :class:`Stack` from a technique, a stack, or names (``("readout", "zne")``).

    Names: ``readout``, ``m3``, ``zne`` (default settings), or ``raw`` / none.
    """
    if mitigation is None:
        return Stack()
    if isinstance(mitigation, Stack):
        return mitigation
    if isinstance(mitigation, Technique):
        return Stack(mitigation)
    names = [mitigation] if isinstance(mitigation, str) else list(mitigation)
    if len(names) == 1 and "+" in str(names[0]):
        names = str(names[0]).split("+")
    made: list[Technique] = []
    for name in names:
        if name == "raw":
            continue
        if name not in TECHNIQUES:
            raise ValidationError(
                f"unknown mitigation {name!r}; choose from {sorted(TECHNIQUES)} (they stack: "
                "('readout', 'zne'))"
            )
        if name in [t.name for t in made]:
            raise ValidationError(f"mitigation {tuple(names)} names a technique twice")
        made.append(TECHNIQUES[name]())
    return Stack(*made)


#: Techniques by name (the classes define their names).
TECHNIQUES: dict[str, type[Technique]] = {t.name: t for t in (Readout, M3, ZNE)}
