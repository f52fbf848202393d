"""The calibration record as typed models: :class:`QuantumRecord` and :class:`NeuroRecord`.

A record is one JSON object per backend (format ``qnm-hw-calibration-record``, version 1; the
file layout is unchanged since version 1 was introduced, so every record written before these
models existed reads as it is). These pydantic models are the one statement of its schema:
:func:`qnm_hw.hardware.records.parse_record` validates a record once, where it enters (read from
disk, or produced by a calibration job's merge), and everything after that (the hardware truth,
the Loihi mapping, ``mitigation = "auto"``, the command line) reads the typed object.

What is checked: identity (format, version, kind, backend, implementation, a 64-hex
fingerprint, versions); every number (strict: a JSON ``true`` or ``"0.5"`` is not a number;
finite; probabilities in [0, 1]; confusion columns summing to 1, ``M[i][j] = P(read i | prep
j)``); qubit indices in range and edges in the coupling map; the mitigation job's budgets,
strategies and recommendations (what ``auto`` reads). A job's own results are kept as written
(each job's file types them); unknown keys are refused, so a hand edit with a typo says so.
"""

from __future__ import annotations

import math
import re
from typing import Annotated, Any, Literal, Self

import pydantic
from pydantic import AfterValidator, Discriminator, Field, StringConstraints, Tag

from qnm_hw.core.registry import NestedValueError

RECORD_FORMAT = "qnm-hw-calibration-record"
RECORD_VERSION = 1
MAX_QUBITS = 1024
MITIGATION_STRATEGIES = ("raw", "readout", "m3", "zne", "readout+zne", "m3+zne")
#: The layers whose scale factors a neuromorphic record may set (the Loihi mapping's).
LAYERS = ("hidden", "guard")

NonEmpty = Annotated[str, StringConstraints(min_length=1)]
# Strict numbers: JSON true, "0.5" or 3.0-for-an-int are refused, as the old validator did.
Probability = Annotated[float, Field(strict=True, ge=0.0, le=1.0, allow_inf_nan=False)]
Qubit = Annotated[int, Field(strict=True, ge=0, le=MAX_QUBITS)]
Seconds = Annotated[float, Field(strict=True, ge=1e-12, le=1e3, allow_inf_nan=False)]
Duration = Annotated[float, Field(strict=True, ge=0.0, le=1.0, allow_inf_nan=False)]
Score = Annotated[float, Field(strict=True, ge=0.0, le=1e6, allow_inf_nan=False)]
Factor = Annotated[float, Field(strict=True, ge=1e-3, le=1e3, allow_inf_nan=False)]
Source = Literal["measured", "reported"]


class _Model(pydantic.BaseModel):
    """Records are read-only once validated (change one with ``merged``); unknown keys refused."""

    model_config = pydantic.ConfigDict(extra="forbid", frozen=True)


def _stochastic(m: list[list[float]]) -> list[list[float]]:
    """A square matrix whose columns sum to 1 (``M[i][j] = P(read i | prepared j)``)."""
    d = len(m)
    if any(len(row) != d for row in m):
        raise ValueError(f"must be a square {d}x{d} matrix")
    for j in range(d):
        col = math.fsum(row[j] for row in m)
        if abs(col - 1.0) > 1e-6:
            raise ValueError(f"column {j} sums to {col:.6g}, not 1 (M[i][j] = P(read i | prep j))")
    return m


Confusion = Annotated[
    list[Annotated[list[Probability], Field(min_length=2, max_length=2)]],
    Field(min_length=2, max_length=2),
    AfterValidator(_stochastic),
]


def _edge_key(key: str) -> str:
    if not re.fullmatch(r"\d{1,4}-\d{1,4}", key):
        raise ValueError(f"edge key {key!r} must look like 'a-b'")
    return key


def _table_kind(v: Any) -> str | None:
    return "per-qubit" if isinstance(v, list) else "per-edge" if isinstance(v, dict) else None


#: A gate's errors: per qubit (a list) or per edge (``{"a-b": error}``).
GateTable = Annotated[
    Annotated[list[Probability], Tag("per-qubit")]
    | Annotated[dict[Annotated[str, AfterValidator(_edge_key)], Probability], Tag("per-edge")],
    Discriminator(
        _table_kind,
        custom_error_type="gate_table",
        custom_error_message="must be a per-qubit list or a per-edge table {'a-b': error}",
    ),
]
#: Loc parts pydantic adds for the union members above (not field names).
UNION_TAGS = frozenset({"per-qubit", "per-edge"})


class CorrelatedReadout(_Model):
    """The full ``2^k x 2^k`` confusion matrix of a small qubit set (k <= 6)."""

    qubits: Annotated[list[Qubit], Field(min_length=1, max_length=6)]
    matrix: Annotated[list[list[Probability]], AfterValidator(_stochastic)]
    shots: Annotated[int, Field(strict=True, ge=1)] | None = None

    @pydantic.model_validator(mode="after")
    def _shape(self) -> CorrelatedReadout:
        if len(set(self.qubits)) != len(self.qubits):
            raise NestedValueError("qubits", "must be distinct qubit indices")
        if len(self.matrix) != 2 ** len(self.qubits):
            raise NestedValueError(
                "matrix",
                f"must be {2 ** len(self.qubits)}x{2 ** len(self.qubits)} for "
                f"{len(self.qubits)} qubits",
            )
        return self


class JobEntry(_Model):
    """One job's entry in a record: when, from which job file, its settings, raw data, results.

    ``results`` is the job's own (its file types them); the hardware reads only the record's
    device fields, which the job's merge wrote.
    """

    created: NonEmpty
    source: str = ""
    settings: dict[str, Any] = {}
    raw: Any = None
    results: dict[str, Any] = {}


class StrategyScore(_Model):
    """One mitigation strategy at one shot budget: its error over the known-answer circuits."""

    rmse: Score
    bias: Score
    variance: Score
    analytic_variance: Annotated[float, Field(strict=True, allow_inf_nan=False)] | None = None


Strategy = Literal["raw", "readout", "m3", "zne", "readout+zne", "m3+zne"]


class MitigationBudget(_Model):
    """Every strategy's scores at one shot budget, and the one recommended."""

    shots: Annotated[int, Field(strict=True, ge=1, le=1_000_000_000)]
    strategies: dict[Strategy, StrategyScore]
    recommended: list[str]

    @pydantic.field_validator("recommended")
    @classmethod
    def _known(cls, v: list[str]) -> list[str]:
        if "+".join(v or ["raw"]) not in MITIGATION_STRATEGIES:
            raise ValueError(f"{v!r} is not one of {MITIGATION_STRATEGIES}")
        return v


class MitigationResults(_Model):
    """The mitigation job's results: one entry per shot budget (what ``auto`` reads)."""

    budgets: Annotated[list[MitigationBudget], Field(min_length=1)]


class MitigationEntry(JobEntry):
    """The mitigation job's entry: typed results; ``settings.zne`` rebuilds its ZNE."""

    results: MitigationResults  # type: ignore[assignment]

    @pydantic.field_validator("settings")
    @classmethod
    def _zne(cls, v: dict[str, Any]) -> dict[str, Any]:
        if not isinstance(v.get("zne", {}), dict):
            raise NestedValueError("zne", "must be a table of ZNE settings")
        return v

    def zne_settings(self) -> dict[str, Any]:
        """The ZNE settings every ZNE strategy of the job used."""
        return dict(self.settings.get("zne", {}))


class _Jobs(_Model):
    """The ``jobs`` table: shipped jobs by name, any other registered job as a plain entry."""

    model_config = pydantic.ConfigDict(extra="allow", frozen=True)
    __pydantic_extra__: dict[str, JobEntry] = Field(init=False)

    def entries(self) -> dict[str, JobEntry]:
        """Every job entry the record holds, by job name."""
        out = {k: getattr(self, k) for k in type(self).model_fields if getattr(self, k)}
        return {**out, **(self.__pydantic_extra__ or {})}

    def names(self) -> list[str]:
        """The names of the jobs the record holds."""
        return list(self.entries())


class QuantumJobs(_Jobs):
    """A quantum record's jobs."""

    readout: JobEntry | None = None
    gates: JobEntry | None = None
    mitigation: MitigationEntry | None = None


class NeuroJobs(_Jobs):
    """A neuromorphic record's jobs."""

    quantization: JobEntry | None = None
    timing: JobEntry | None = None


class RecordHeader(_Model):
    """What every record says of itself: format, identity, when, with which libraries."""

    format: str
    format_version: int
    kind: Literal["quantum", "neuromorphic"]
    backend: NonEmpty
    implementation: NonEmpty
    fingerprint: Annotated[str, StringConstraints(pattern=r"^[0-9a-f]{64}$")]
    fingerprint_inputs: dict[str, Any] = {}
    created: NonEmpty
    versions: dict[str, str]
    sources: dict[str, Source] = {}

    @pydantic.field_validator("format")
    @classmethod
    def _format(cls, v: str) -> str:
        if v != RECORD_FORMAT:
            raise ValueError(f"is {v!r}: this is not a calibration record ({RECORD_FORMAT!r})")
        return v

    @pydantic.field_validator("format_version")
    @classmethod
    def _version(cls, v: int) -> int:
        if v != RECORD_VERSION:
            raise ValueError(f"{v!r} is unknown (this build reads version {RECORD_VERSION})")
        return v

    def merged(self, **changes: Any) -> Self:
        """A new record with ``changes`` applied, validated (a job's merge produces one)."""
        return type(self).model_validate({**self.to_json(), **changes})

    def with_job(self, name: str, entry: JobEntry) -> Self:
        """A new record holding ``entry`` as job ``name``'s (replacing an older one)."""
        jobs = dict(self.to_json().get("jobs", {}))
        jobs[name] = entry.model_dump(mode="json", exclude_unset=True)
        return self.merged(jobs=jobs)

    def to_json(self) -> dict[str, Any]:
        """The record as the JSON object written to disk (keys it was never given left out)."""
        return self.model_dump(mode="json", exclude_unset=True)


class QuantumDevice(_Model):
    """A device description: qubits, coupling, readout confusions, gate errors, T1/T2.

    The fields a quantum record adds to its header (a record *is* one); on its own it is what
    :func:`~qnm_hw.hardware.quantum.truth.calibrated_target` and readout mitigation read.
    """

    num_qubits: Annotated[int, Field(strict=True, ge=1, le=MAX_QUBITS)]
    coupling_map: list[Annotated[list[Qubit], Field(min_length=2, max_length=2)]]
    readout_confusion: list[Confusion]
    readout_qubits: list[Qubit] | None = None
    gate_errors: dict[str, GateTable] = {}
    gate_durations: dict[str, Duration] = {}
    t1: list[Seconds] | None = None
    t2: list[Seconds] | None = None
    correlated_readout: list[CorrelatedReadout] = []
    sources: dict[str, Source] = {}

    @pydantic.model_validator(mode="after")
    def _in_range(self) -> QuantumDevice:
        n = self.num_qubits
        _qubits_below(n, "coupling_map", [q for e in self.coupling_map for q in e])
        _length(n, "readout_confusion", self.readout_confusion)
        if self.readout_qubits is not None:
            _qubits_below(n, "readout_qubits", self.readout_qubits)
            if len(set(self.readout_qubits)) != len(self.readout_qubits):
                raise NestedValueError("readout_qubits", "must be distinct qubit indices")
        for key in ("t1", "t2"):
            if getattr(self, key) is not None:
                _length(n, key, getattr(self, key))
        for i, c in enumerate(self.correlated_readout):
            _qubits_below(n, f"correlated_readout.{i}.qubits", c.qubits)
        self._check_gate_tables()
        return self

    def _check_gate_tables(self) -> None:
        edges = {tuple(sorted(e)) for e in self.coupling_map}
        for name, table in self.gate_errors.items():
            if isinstance(table, list):
                _length(self.num_qubits, f"gate_errors.{name}", table)
                continue
            for key in table:
                a, b = (int(x) for x in key.split("-"))
                if tuple(sorted((a, b))) not in edges:
                    raise NestedValueError(
                        f"gate_errors.{name}.{key}", "this edge is not in the coupling map"
                    )

    def measured_readout_qubits(self) -> list[int]:
        """The qubits whose readout confusion was *measured* (empty if none was)."""
        if self.sources.get("readout_confusion") != "measured":
            return []
        qubits = self.readout_qubits
        return list(range(self.num_qubits)) if qubits is None else list(qubits)


def _qubits_below(n: int, key: str, qubits: list[int]) -> None:
    bad = [q for q in qubits if q >= n]
    if bad:
        raise NestedValueError(key, f"names qubit {bad[0]}, outside 0..{n - 1}")


def _length(n: int, key: str, values: list) -> None:
    if len(values) != n:
        raise NestedValueError(key, f"has {len(values)} entries, one per qubit ({n}) needed")


class QuantumRecord(RecordHeader, QuantumDevice):
    """A quantum backend's record: header, device description, the jobs that measured it."""

    kind: Literal["quantum"] = "quantum"
    jobs: QuantumJobs = QuantumJobs()

    @property
    def mitigation(self) -> MitigationEntry | None:
        """The mitigation job's entry (what ``mitigation = "auto"`` reads), if it ran."""
        return self.jobs.mitigation


class NeuroRecord(RecordHeader):
    """A neuromorphic backend's record: header, fitted scale factors, the jobs."""

    kind: Literal["neuromorphic"] = "neuromorphic"
    #: Per-layer multipliers of the Loihi mapping's computed bound (the quantization job's).
    scale_factors: dict[Literal["hidden", "guard"], Factor] | None = None
    jobs: NeuroJobs = NeuroJobs()


Record = QuantumRecord | NeuroRecord


def describe_errors(err: pydantic.ValidationError, limit: int = 3) -> str:
    """A record's validation errors on one line: ``field.path: what is wrong; ...``."""
    parts: list[str] = []
    for e in err.errors():
        loc = [str(p) for p in e["loc"] if p not in UNION_TAGS and p != "[key]"]
        msg = e["msg"]
        error = e.get("ctx", {}).get("error")
        if e["type"] == "value_error" and error is not None:
            msg = str(error)  # our validators' own words, without pydantic's prefix
            loc += [getattr(error, "key", "")] if getattr(error, "key", "") else []
        if e["type"] == "extra_forbidden":
            msg = "unknown key (no job writes it: check the spelling)"
        parts.append(f"{'.'.join(loc) or 'the record'}: {msg}")
    unique = list(dict.fromkeys(parts))
    more = f" (and {len(unique) - limit} more)" if len(unique) > limit else ""
    return "; ".join(unique[:limit]) + more


#: The model of each record kind.
MODELS: dict[str, type[QuantumRecord] | type[NeuroRecord]] = {
    "quantum": QuantumRecord,
    "neuromorphic": NeuroRecord,
}
