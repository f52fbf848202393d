"""The ``readout`` job: prepare-and-measure confusion matrices of the qubits in use.

All-0, all-1 and one circuit per qubit with only that qubit in 1. Per qubit, every shot where it
was prepared in 0 (resp. 1) is pooled, giving ``P(read 1 | 0)`` and ``P(read 0 | 1)`` with
binomial standard errors: the tensored confusion model. For a small qubit set
(``correlated_qubits``, <= 6) all ``2^k`` basis states are prepared too, giving the full
correlated matrix. The record's confusions of the measured qubits become ``measured``: readout
mitigation inverts them, and ``mitigation = "auto"`` without a mitigation job chooses readout.
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar

import numpy as np
from pydantic import Field

from qnm_hw.calibration.base import CalibrationJob, JobContext, JobResult, Results
from qnm_hw.calibration.circuits import measure_circuit, qubits_in_use, run_isa
from qnm_hw.core.config import Section
from qnm_hw.core.errors import ConfigError
from qnm_hw.hardware.quantum.backend import QuantumBackend
from qnm_hw.hardware.record_schema import QuantumRecord

# Strict: a TOML true is not a count (pydantic would read it as 1).
Count = Annotated[int, Field(ge=1, le=10_000_000, strict=True)]
NonNegInt = Annotated[int, Field(ge=0, le=10_000_000, strict=True)]


class ReadoutSettings(Section):
    """``readout``: prepare-and-measure shots, the qubits in use, and correlated qubit sets.

    ``qubits`` (default: all of a device up to 16 qubits, else the ``width`` the noise-adaptive
    layout picks for a line; :func:`~qnm_hw.calibration.circuits.qubits_in_use`).
    """

    shots: Count
    correlated_qubits: list[list[NonNegInt]] = []
    qubits: list[NonNegInt] | None = None
    width: Count = 6


class ReadoutResults(Results):
    """Per measured qubit (in ``qubits`` order): confusion, flip rates and their errors."""

    qubits: list[int]
    readout_confusion: list[list[list[float]]]
    p1_given_0: list[float]
    p0_given_1: list[float]
    stderr_p1_given_0: list[float]
    stderr_p0_given_1: list[float]
    shots_prepared_0: list[float]
    shots_prepared_1: list[float]
    correlated_readout: list[dict[str, Any]]


class ReadoutJob(CalibrationJob):
    """Tensored (and optionally correlated) readout confusion matrices; module docstring."""

    name = "readout"
    kind = "quantum"
    description = "prepare-and-measure confusion matrices of the qubits in use"
    order = 10
    Settings: ClassVar[type[Section]] = ReadoutSettings

    def run(
        self, backend: QuantumBackend, settings: ReadoutSettings, record: Any, context: JobContext
    ) -> JobResult:
        """Prepare and measure; pool the shots per qubit (module docstring)."""
        n = backend.target.num_qubits
        qubits = qubits_in_use(backend, settings.qubits, settings.width)
        k, shots = len(qubits), settings.shots
        preps = [[0] * k, [1] * k] + [[int(i == j) for i in range(k)] for j in range(k)]
        counts = run_isa(backend, [measure_circuit(n, qubits, p) for p in preps], shots)
        outcomes = np.arange(2**k)
        n0, r0, n1, r1 = (np.zeros(k) for _ in range(4))
        raw = []
        for prep, c in zip(preps, counts, strict=True):
            raw.append({"prepared": prep, "counts": {int(o): int(c[o]) for o in np.flatnonzero(c)}})
            ones = np.array([c[(outcomes >> i) & 1 == 1].sum() for i in range(k)], dtype=float)
            p = np.array(prep, dtype=bool)
            n0 += np.where(~p, shots, 0)
            r0 += np.where(~p, ones, 0)
            n1 += np.where(p, shots, 0)
            r1 += np.where(p, shots - ones, 0)
        a, b = r0 / n0, r1 / n1  # P(read 1 | 0), P(read 0 | 1), per qubit in ``qubits`` order
        results = ReadoutResults(
            qubits=qubits,
            readout_confusion=[[[1 - a[i], b[i]], [a[i], 1 - b[i]]] for i in range(k)],
            p1_given_0=a.tolist(),
            p0_given_1=b.tolist(),
            stderr_p1_given_0=np.sqrt(a * (1 - a) / n0).tolist(),
            stderr_p0_given_1=np.sqrt(b * (1 - b) / n1).tolist(),
            shots_prepared_0=n0.tolist(),
            shots_prepared_1=n1.tolist(),
            correlated_readout=_correlated(backend, settings.correlated_qubits, shots),
        )
        given = settings.model_dump(exclude_unset=True)
        return JobResult({"shots": shots, **given}, raw, results)

    def merge(self, record: QuantumRecord, result: JobResult) -> QuantumRecord:
        """The measured qubits' confusions, the correlated matrices; readout now ``measured``."""
        res = result.results
        assert isinstance(res, ReadoutResults)
        confusion = list(record.readout_confusion)
        for q, m in zip(res.qubits, res.readout_confusion, strict=True):
            confusion[q] = m
        return record.merged(
            readout_confusion=confusion,
            readout_qubits=sorted(set(record.measured_readout_qubits()) | set(res.qubits)),
            correlated_readout=res.correlated_readout,
            sources={**record.sources, "readout_confusion": "measured"},
        )

    def summary(self, result: JobResult) -> str:
        """``N qubits; worst P(0|1) p (qQ)``."""
        res = result.results
        assert isinstance(res, ReadoutResults)
        worst = max(range(len(res.p0_given_1)), key=lambda i: res.p0_given_1[i])
        return (
            f"{len(res.qubits)} qubits; worst P(0|1) {res.p0_given_1[worst]:.3f} "
            f"(q{res.qubits[worst]})"
        )


def _correlated(backend: QuantumBackend, groups: list[list[int]], shots: int) -> list[dict]:
    """Full ``2^k x 2^k`` confusion matrices of the ``correlated_qubits`` sets (k <= 6)."""
    n = backend.target.num_qubits
    out = []
    for group in groups:
        group = [int(q) for q in group]
        if not 1 <= len(group) <= 6 or any(not 0 <= q < n for q in group):
            raise ConfigError(f"correlated_qubits {group} must be 1..6 qubits of 0..{n - 1}")
        k = len(group)
        states = [[(j >> i) & 1 for i in range(k)] for j in range(2**k)]
        cc = run_isa(backend, [measure_circuit(n, group, s) for s in states], shots)
        matrix = np.stack([c / shots for c in cc], axis=1)  # column j = prepared state j
        out.append({"qubits": group, "matrix": matrix.tolist(), "shots": shots})
    return out
