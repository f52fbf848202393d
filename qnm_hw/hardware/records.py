"""Calibration records: where they are, which one a backend uses, reading, writing, identity.

A record is one JSON object per backend, typed by :mod:`qnm_hw.hardware.record_schema`
(:class:`QuantumRecord`: identity, the device description of
:mod:`qnm_hw.hardware.quantum.devices`, the jobs; :class:`NeuroRecord`: identity, the Loihi
mapping's ``scale_factors``, the jobs)::

    {"format": "qnm-hw-calibration-record", "format_version": 1,
     "kind": "quantum" | "neuromorphic", "backend": "aer-noisy", "implementation": "aer",
     "fingerprint": "<sha256>", "fingerprint_inputs": {...}, "created": "<ISO 8601, UTC>",
     "versions": {"qiskit": "2.4.2", ...},
     # quantum
     "num_qubits": N, "coupling_map": [[a, b], ...], "readout_confusion": [...],
     "gate_errors": {"sx": [...], "x": [...], "cx": {"a-b": e}}, "gate_durations": {...},
     "t1": [...], "t2": [...], "correlated_readout": [{"qubits": [...], "matrix": [...]}],
     "sources": {"readout_confusion": "measured" | "reported", ...},
     # neuromorphic
     "scale_factors": {"hidden": f, "guard": g},
     "jobs": {"readout": {"created", "source", "settings", "raw", "results"}, ...}}

A record is validated once, where it enters: read from disk (:func:`read_record`, strict JSON,
bounded size, then the models), or produced by a calibration job's merge
(:meth:`~qnm_hw.hardware.record_schema.RecordHeader.merged`). A malformed one is one line naming
the file and the field (:class:`~qnm_hw.core.errors.FileFormatError`).

**Which record a backend uses** (:func:`choose_record`; ``load_backend`` of both kinds applies it
once, when the backend is built):

1. an explicit one: ``--calibration FILE``, ``quantum.calibration`` in a run config, or the
   ``calibration=`` argument of :func:`qnm_hw.hardware.quantum.load_backend`;
2. else the user's record for that profile: the one ``qnm-hw calibrate`` wrote without
   ``--out`` (``user_records_dir()/<profile name>.json``; calibrate extends it in place, so it
   is the newest measurement of that backend);
3. else the profile's own ``calibration`` option (the shipped record, for shipped profiles).

The backend keeps a :class:`RecordSource` (path, SHA-256 of the file's bytes, which of the three
chose it, the record's date), which every run writes into its ``provenance.json``.

The **fingerprint** is the SHA-256 of the implementation, the profile's *physical* options
(:data:`NON_PHYSICAL_OPTIONS` are left out: seeds, shot counts, threads, the record pointer
itself, and an Aer device's drift factors) and the device's structure (qubits, coupling,
instruction names: not its drifting error numbers, which are what a calibration measures).
A record whose fingerprint, implementation or library versions (major.minor of the packages
that simulate or drive the backend) differ from the backend's is *stale* and refused with a
message naming the difference, unless forced.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import pydantic

from qnm_hw.core.atomic import read_regular, write_json_atomic
from qnm_hw.core.errors import ConfigError, FileFormatError
from qnm_hw.core.parsing import loads_json
from qnm_hw.core.provenance import library_versions, utc_now
from qnm_hw.hardware.record_schema import (
    MODELS,
    RECORD_FORMAT,
    RECORD_VERSION,
    NeuroRecord,
    QuantumRecord,
    Record,
    describe_errors,
)

if TYPE_CHECKING:
    from qnm_hw.core.registry import Backend, Profile

MAX_RECORD_BYTES = 8 * 1024 * 1024

#: Profile options that do not change what the hardware does (left out of the fingerprint).
NON_PHYSICAL_OPTIONS = frozenset(
    {
        "calibration",
        "accept_stale_calibration",
        "seed",
        "shots",
        "max_parallel_threads",
        "threads",
        "runtime_parameter_bind",
        "fusion_threshold",
        "sampling",
        "journal",
        "result_timeout_s",
        "mode",
        "account_file",
        "optimization_level",
        # An Aer device's errors grown since calibration (the robustness evaluation's drifted
        # device): drifting error numbers, which a calibration measures, like the Target's.
        "noise_scale",
        "readout_drift",
    }
)

#: Packages whose major.minor version a record of each implementation must match.
VERSION_PACKAGES: dict[str, tuple[str, ...]] = {
    "aer": ("qiskit", "qiskit-aer"),
    "ibm-runtime": ("qiskit", "qiskit-ibm-runtime"),
    "nengo-loihi": ("nengo", "nengo-loihi"),
    "nengo": ("nengo",),
    "torch-lif": ("torch",),
}

__all__ = [
    "NeuroRecord",
    "QuantumRecord",
    "Record",
    "RecordChoice",
    "RecordSource",
    "choose_record",
    "load_record",
    "new_record",
    "open_record",
    "parse_record",
    "read_record",
    "write_record",
]


def shipped_records_dir() -> Path:
    """The reference records shipped with the package (``calibration/records/``)."""
    return Path(str(resources.files("qnm_hw") / "calibration_data" / "records"))


def user_records_dir() -> Path:
    """Where ``qnm-hw calibrate`` writes without ``--out``: the XDG data folder, never the package.

    ``$XDG_DATA_HOME/qnm-hw/calibration`` (default ``~/.local/share/qnm-hw/calibration``), as
    the XDG Base Directory specification puts user data; the shipped records stay read-only.
    """
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "qnm-hw" / "calibration"


def user_record_path(profile_name: str) -> Path:
    """The user's record of a profile: ``user_records_dir()/<profile name>.json``."""
    return user_records_dir() / f"{profile_name}.json"


def _major_minor(v: str) -> str:
    return ".".join(v.split("+")[0].split(".")[:2])


# ----------------------------------------------------------------------------- fingerprint
def device_description(backend: Backend) -> dict[str, Any]:
    """The structural description of a backend's hardware that enters its fingerprint."""
    if backend.kind == "quantum":  # the registry guarantees a QuantumBackend for this kind
        return backend.device_truth.structure()  # type: ignore[attr-defined]
    return {"kind": backend.kind}


def fingerprint_inputs(backend: Backend) -> dict[str, Any]:
    """What the fingerprint hashes (kept in the record, so a mismatch can be explained)."""
    opts = backend.options.model_dump(mode="json")
    physical = {k: v for k, v in sorted(opts.items()) if k not in NON_PHYSICAL_OPTIONS}
    return {
        "implementation": backend.profile.implementation,
        "options": physical,
        "device": device_description(backend),
    }


def fingerprint(backend: Backend) -> str:
    """SHA-256 of :func:`fingerprint_inputs`."""
    text = json.dumps(fingerprint_inputs(backend), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def new_record(backend: Backend) -> Record:
    """An empty record for ``backend``: identity and versions, no jobs yet.

    A quantum record starts from the device as it reports itself
    (:meth:`~qnm_hw.hardware.quantum.truth.HardwareTruth.record_fields`, every source
    ``reported``); each job replaces what it measured.

    Raises:
        ConfigError: an ideal quantum device (nothing to calibrate).
    """
    data: dict[str, Any] = {
        "format": RECORD_FORMAT,
        "format_version": RECORD_VERSION,
        "kind": backend.kind,
        "backend": backend.name,
        "implementation": backend.profile.implementation,
        "fingerprint": fingerprint(backend),
        "fingerprint_inputs": fingerprint_inputs(backend),
        "created": utc_now(),
        "versions": library_versions(),
        "sources": {},
        "jobs": {},
    }
    if backend.kind == "quantum":  # the registry guarantees a QuantumBackend for this kind
        data.update(backend.device_truth.record_fields())  # type: ignore[attr-defined]
        data["sources"] = dict.fromkeys(
            ("readout_confusion", "gate_errors", "gate_durations", "t1", "t2"), "reported"
        )
    return parse_record(data, f"the new record of {backend.name}")


# ------------------------------------------------------------------------------ validation
def _fail(where: str, what: str) -> FileFormatError:
    return FileFormatError(
        f"calibration record {where}: {what}; re-run `qnm-hw calibrate` to write a valid one"
    )


def parse_record(data: Any, where: str = "(in memory)") -> Record:
    """Validate a record's JSON object into its typed model (the one check of a record).

    Raises:
        FileFormatError: not a record, an unknown format version or kind, or a field that is
            missing, unknown or out of range (one line naming ``where`` and the field).
    """
    if not isinstance(data, dict):
        raise _fail(where, "must hold a JSON object")
    if data.get("format") != RECORD_FORMAT:
        raise _fail(where, f"is not a calibration record (format must be {RECORD_FORMAT!r})")
    model = MODELS.get(data.get("kind"))  # type: ignore[arg-type]
    if model is None:
        raise _fail(where, f"kind must be quantum or neuromorphic, got {data.get('kind')!r}")
    try:
        return model.model_validate(data)
    except pydantic.ValidationError as err:
        raise _fail(where, describe_errors(err)) from None


def _read(path: str | Path) -> tuple[Record, str]:
    """A record file, validated, and the SHA-256 of its bytes."""
    p = Path(path)
    if not os.path.lexists(p):
        raise ConfigError(
            f"calibration record {p} does not exist; write it with `qnm-hw calibrate`"
        )
    raw = read_regular(p, MAX_RECORD_BYTES, "calibration record")
    rec = parse_record(loads_json(raw, f"calibration record {p}"), str(p))
    return rec, hashlib.sha256(raw).hexdigest()


def read_record(path: str | Path) -> Record:
    """Read and validate a record file (no identity check; see :func:`load_record`)."""
    return _read(path)[0]


def staleness(rec: Record, backend: Backend) -> str | None:
    """Why ``rec`` does not describe ``backend`` (None if it does)."""
    if rec.kind != backend.kind:
        return f"it is a {rec.kind} record and {backend.name} a {backend.kind} backend"
    impl = backend.profile.implementation
    if rec.implementation != impl:
        return f"it was measured on implementation {rec.implementation!r}, not {impl!r}"
    fp = fingerprint(backend)
    if rec.fingerprint != fp:
        old = rec.fingerprint_inputs
        new = fingerprint_inputs(backend)
        diff = sorted(
            k
            for k in set(old) | set(new)
            if json.dumps(old.get(k), sort_keys=True) != json.dumps(new.get(k), sort_keys=True)
        )
        return (
            f"it was measured on backend {rec.backend!r} with fingerprint "
            f"{rec.fingerprint[:12]} and {backend.name!r} has {fp[:12]} "
            f"(differs in: {', '.join(diff) or 'unknown'})"
        )
    now = library_versions()
    for pkg in VERSION_PACKAGES.get(impl, ()):
        was, cur = rec.versions.get(pkg), now.get(pkg)
        if was is None or cur is None or _major_minor(was) != _major_minor(cur):
            return f"it was measured with {pkg} {was}, and {cur} is installed"
    return None


def _stale_error(path: str | Path, backend: Backend, why: str, hint: str = "") -> ConfigError:
    flag = "quantum" if backend.kind == "quantum" else "neuro"
    return ConfigError(
        f"calibration record {path} is stale for backend {backend.name!r}: {why}; re-run "
        f"`qnm-hw calibrate --{flag} {backend.name}`, or accept it anyway with --force "
        f"(profile option accept_stale_calibration = true){hint}"
    )


def load_record(path: str | Path, backend: Backend | None = None, *, force: bool = False) -> Record:
    """Read, validate and (with ``backend``) identity-check a record.

    Raises:
        ConfigError: missing file, or a stale record (other backend, fingerprint or library
            version) and not ``force``.
        FileFormatError: corrupt, hostile or nonsensical content.
    """
    rec = read_record(path)
    if backend is not None and not force:
        why = staleness(rec, backend)
        if why is not None:
            raise _stale_error(path, backend, why)
    return rec


# --------------------------------------------------------------------- which record a run uses
#: Which rule chose a record (module docstring): the caller's, the user's newest, the profile's.
Origin = Literal["explicit", "user", "profile", "in memory"]


@dataclass(frozen=True)
class RecordChoice:
    """The record file a backend is to use, and the rule that chose it."""

    path: Path
    origin: Origin


@dataclass(frozen=True)
class RecordSource:
    """The record a backend applied: where from, its bytes' SHA-256, why it, when measured."""

    path: str
    sha256: str
    origin: Origin
    created: str

    @classmethod
    def in_memory(cls, record: Record, label: str = "(in memory)") -> RecordSource:
        """A record that never was a file (a calibration run's, a test's)."""
        text = json.dumps(record.to_json(), sort_keys=True, separators=(",", ":"))
        return cls(label, hashlib.sha256(text.encode()).hexdigest(), "in memory", record.created)

    def as_json(self) -> dict[str, str]:
        """What a run's ``provenance.json`` says of it."""
        return {
            "path": self.path,
            "sha256": self.sha256,
            "origin": self.origin,
            "created": self.created,
        }

    def describe(self) -> str:
        """One phrase: ``PATH (user record of 2025-..., sha256 0123456789ab)``."""
        return f"{self.path} ({self.origin} record of {self.created}, sha256 {self.sha256[:12]})"


def choose_record(
    profile: Profile,
    explicit: str | os.PathLike[str] | None,
    profile_default: str | None,
    *,
    user: bool = True,
) -> RecordChoice | None:
    """The record a backend of ``profile`` uses: explicit > the user's > the profile's.

    Args:
        profile: The backend's profile (its name keys the user's record).
        explicit: The record the caller names (``--calibration``), or None.
        profile_default: The profile's ``calibration`` option, or None.
        user: Consider the user's record (False for a backend not built from a profile file,
            or one being calibrated).
    """
    if explicit:
        return RecordChoice(resolve_record_path(os.fspath(explicit), profile.source), "explicit")
    if user:
        mine = user_record_path(profile.name)
        if mine.is_file():
            return RecordChoice(mine, "user")
    if profile_default:
        return RecordChoice(resolve_record_path(profile_default, profile.source), "profile")
    return None


def open_record(
    choice: RecordChoice, backend: Backend, *, force: bool = False
) -> tuple[Record, RecordSource]:
    """Read the chosen record once, check it describes ``backend``, say where it came from.

    Raises:
        ConfigError: missing, of the other kind (even with ``force``), or stale and not
            ``force`` (the message says how to fix it, and for the user's record how to
            bypass it).
        FileFormatError: corrupt content.
    """
    rec, digest = _read(choice.path)
    if rec.kind != backend.kind:
        raise ConfigError(
            f"calibration record {choice.path} is a {rec.kind} record and {backend.name!r} a "
            f"{backend.kind} backend; name a {backend.kind} record"
        )
    why = None if force else staleness(rec, backend)
    if why is not None:
        hint = ""
        if choice.origin == "user":
            hint = (
                f"; it is your record of {backend.name} in the user data folder, which runs use "
                "before the profile's: name another with --calibration FILE"
            )
        raise _stale_error(choice.path, backend, why, hint)
    return rec, RecordSource(str(choice.path), digest, choice.origin, rec.created)


def resolve_record_path(value: str, profile_source: str = "") -> Path:
    """A profile's ``calibration`` value as a path.

    Absolute paths are used as given; a relative one is looked up next to the profile file, then
    in the shipped records folder (so ``calibration = "aer-noisy.json"`` names the reference
    record wherever the package is installed).
    """
    p = Path(value).expanduser()
    if p.is_absolute():
        return p
    candidates = []
    if profile_source:
        candidates.append(Path(profile_source).parent / p)
    candidates.append(shipped_records_dir() / p)
    for c in candidates:
        if c.is_file():
            return c
    return candidates[0]


def write_record(path: str | Path, rec: Record) -> Path:
    """Write a (validated) record atomically (temp file, fsync, rename)."""
    return write_json_atomic(path, rec.to_json())
