"""The ``gates`` job: per-qubit ``sx`` and per-edge two-qubit gate errors by echo decay.

A cheap echo estimator instead of randomised benchmarking (qiskit-experiments 0.14.2 installs
beside numpy 1.26 but bypasses this backend seam and its compile path, and costs minutes per
qubit): ``m`` repetitions of a self-inverse gate sequence (``sx`` x 4k is the identity;
``cx``/``ecr``/``cz`` x 2k too) from ``|0...0>``, the survival probability fitted with
``A lambda^m + B`` (``A``, ``B`` absorb state preparation and readout), and the error per gate of
a depolarising channel with that decay, ``r = (d - 1)(1 - lambda) / d``. Under Aer's device
noise model (depolarising + thermal relaxation, scaled so the gate error equals the Target's)
``r`` recovers the Target's error. Limitation: coherent errors that cancel over an echo are
invisible (RB's random Cliffords would twirl them). The record's gate errors of the measured
qubits and edges become ``measured``: the noise-adaptive layout scores them.
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar

import numpy as np
from pydantic import Field
from qiskit import QuantumCircuit
from scipy.optimize import curve_fit

from qnm_hw.calibration.base import CalibrationJob, JobContext, JobResult, Results
from qnm_hw.calibration.circuits import edges_among, qubits_in_use, run_isa
from qnm_hw.core.config import Section
from qnm_hw.core.errors import ConfigError
from qnm_hw.hardware.quantum.backend import QuantumBackend
from qnm_hw.hardware.quantum.truth import two_qubit_gate
from qnm_hw.hardware.record_schema import QuantumRecord

Count = Annotated[int, Field(ge=1, le=10_000_000, strict=True)]
NonNegInt = Annotated[int, Field(ge=0, le=10_000_000, strict=True)]


class GatesSettings(Section):
    """``gates``: echo-decay sequence lengths (a decay fit needs at least three)."""

    shots: Count
    single_qubit_lengths: Annotated[list[NonNegInt], Field(min_length=3)]
    two_qubit_lengths: Annotated[list[NonNegInt], Field(min_length=3)]
    qubits: list[NonNegInt] | None = None
    width: Count = 6


class GatesResults(Results):
    """Errors per measured qubit (``sx``, ``x``) and edge (the two-qubit gate), with stderrs."""

    qubits: list[int]
    gate_errors: dict[str, list[float] | dict[str, float]]
    stderr: dict[str, list[float] | dict[str, float]]
    estimator: str


def fit_decay(lengths: np.ndarray, p: np.ndarray, d: int) -> dict[str, float]:
    """Fit ``p(m) = A lambda^m + B``; the error per gate ``(d-1)(1-lambda)/d`` and its stderr."""

    def model(m, a, lam, b):
        return a * lam**m + b

    b0 = 1.0 / d
    p0 = (max(p[0] - b0, 1e-3), 0.99, b0)
    try:
        popt, pcov = curve_fit(
            model, lengths, p, p0=p0, bounds=([0.0, 0.0, 0.0], [1.0, 1.0, 1.0]), maxfev=20000
        )
        lam, lam_err = float(popt[1]), float(np.sqrt(max(pcov[1, 1], 0.0)))
    except (RuntimeError, ValueError):
        lam, lam_err = 1.0, float("inf")
    if not np.isfinite(lam_err):
        lam_err = 1.0
    scale = (d - 1) / d
    return {
        "error": float(np.clip(scale * (1 - lam), 0.0, 1.0)),
        "stderr": float(min(scale * lam_err, 1.0)),
        "decay": lam,
    }


def _circuits(backend: QuantumBackend, qubits, edges, l1, l2, gate2) -> tuple[list, list]:
    """The echo circuits and, per circuit, ``(kind, qubit or edge, length)``."""
    target = backend.target
    n = target.num_qubits
    circuits, index = [], []
    for q in qubits:
        for m in l1:
            qc = QuantumCircuit(n, 1)
            for _ in range(int(m)):
                qc.sx(q)
            qc.measure(q, 0)
            circuits.append(qc)
            index.append(("q", q, int(m)))
    if gate2 is not None:
        op = target.operation_from_name(gate2)
        for a, b in edges:
            qargs = (a, b) if (a, b) in target[gate2] else (b, a)
            for m in l2:
                qc = QuantumCircuit(n, 2)
                for _ in range(int(m)):
                    qc.append(op, list(qargs))
                qc.measure(a, 0)
                qc.measure(b, 1)
                circuits.append(qc)
                index.append(("e", (a, b), int(m)))
    return circuits, index


class GatesJob(CalibrationJob):
    """Echo-decay gate errors of the qubits in use and the edges between them."""

    name = "gates"
    kind = "quantum"
    description = "echo decay of repeated sx (per qubit) and two-qubit gates (per edge)"
    order = 20
    Settings: ClassVar[type[Section]] = GatesSettings

    def run(
        self, backend: QuantumBackend, settings: GatesSettings, record: Any, context: JobContext
    ) -> JobResult:
        """Run the echo circuits and fit each decay (module docstring)."""
        target = backend.target
        qubits = qubits_in_use(backend, settings.qubits, settings.width)
        shots = settings.shots
        l1 = np.array(settings.single_qubit_lengths, dtype=int)
        l2 = np.array(settings.two_qubit_lengths, dtype=int)
        if np.any(l1 % 4) or np.any(l2 % 2):
            raise ConfigError(
                "gates job: single_qubit_lengths must be multiples of 4 (sx^4 = I) and "
                "two_qubit_lengths even (the two-qubit gate is self-inverse)"
            )
        if "sx" not in target.operation_names:
            raise ConfigError("gates job: the device has no 'sx' gate to characterise")
        gate2 = two_qubit_gate(target)
        edges = edges_among(backend, qubits)
        circuits, index = _circuits(backend, qubits, edges, l1, l2, gate2)
        survival: dict[Any, list[float]] = {}
        for (kind, key, _m), c in zip(index, run_isa(backend, circuits, shots), strict=True):
            survival.setdefault((kind, key), []).append(float(c[0] / shots))
        given = settings.model_dump(exclude_unset=True)
        return _fitted(qubits, edges, gate2, survival, l1, l2, given, target.operation_names)

    def merge(self, record: QuantumRecord, result: JobResult) -> QuantumRecord:
        """The measured qubits' and edges' errors into the record; gate errors ``measured``."""
        res = result.results
        assert isinstance(res, GatesResults)
        tables = {k: v.copy() for k, v in record.gate_errors.items()}
        for name, table in res.gate_errors.items():
            old = tables.get(name)
            if isinstance(table, list) and isinstance(old, list):
                for q, e in zip(res.qubits, table, strict=True):
                    old[q] = e
            elif isinstance(table, dict) and isinstance(old, dict):
                old.update(table)
            else:
                tables[name] = table
        return record.merged(
            gate_errors=tables, sources={**record.sources, "gate_errors": "measured"}
        )

    def summary(self, result: JobResult) -> str:
        """``worst sx error e (qQ)``."""
        res = result.results
        assert isinstance(res, GatesResults)
        sx = res.gate_errors["sx"]
        assert isinstance(sx, list)
        worst = max(range(len(sx)), key=lambda i: sx[i])
        return f"worst sx error {sx[worst]:.2e} (q{res.qubits[worst]})"


def _fitted(qubits, edges, gate2, survival, l1, l2, given, operations) -> JobResult:
    """The fitted errors per qubit and edge, with the job's raw survival curves."""
    sx_err, sx_se, raw_q = [], [], {}
    for q in qubits:
        p = np.array(survival[("q", q)])
        fit = fit_decay(l1.astype(float), p, 2)
        sx_err.append(fit["error"])
        sx_se.append(fit["stderr"])
        raw_q[str(q)] = p.tolist()
    gate_errors: dict[str, Any] = {"sx": sx_err}
    if "x" in operations:
        gate_errors["x"] = list(sx_err)  # x is one calibrated pulse like sx on these devices
    e_err, e_se, raw_e = {}, {}, {}
    if gate2 is not None:
        for a, b in edges:
            p = np.array(survival[("e", (a, b))])
            fit = fit_decay(l2.astype(float), p, 4)
            e_err[f"{a}-{b}"] = fit["error"]
            e_se[f"{a}-{b}"] = fit["stderr"]
            raw_e[f"{a}-{b}"] = p.tolist()
        gate_errors[gate2] = e_err
    results = GatesResults(
        qubits=qubits,
        gate_errors=gate_errors,
        stderr={"sx": sx_se, gate2 or "two_qubit": e_se},
        estimator="echo decay A lambda^m + B, r = (d-1)(1-lambda)/d",
    )
    raw = {"single_qubit_survival": raw_q, "two_qubit_survival": raw_e}
    return JobResult({**given, "two_qubit_gate": gate2}, raw, results)
