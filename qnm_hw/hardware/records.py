"""Calibration records: one JSON file per backend, validated on every load.

A record holds what the calibration jobs measured on one backend, and enough identity to refuse
it on another::

    {"format": "qnm-hw-calibration-record", "format_version": 1,
     "kind": "quantum" | "neuromorphic", "backend": "aer-noisy", "implementation": "aer",
     "fingerprint": "<sha256>", "fingerprint_inputs": {...}, "created": "<ISO 8601, UTC>",
     "versions": {"qiskit": "2.4.2", ...},
     # quantum: the device description of qnm_hw.hardware.quantum.devices (an Aer ``device``)
     "num_qubits": N, "coupling_map": [[a, b], ...], "readout_confusion": [...],
     "gate_errors": {"sx": [...], "x": [...], "cx": {"a-b": e}}, "gate_durations": {...},
     "t1": [...], "t2": [...], "correlated_readout": [{"qubits": [...], "matrix": [...]}],
     "sources": {"readout_confusion": "measured" | "reported", ...},
     # neuromorphic: per-layer scale factors read by the Loihi runner
     "scale_factors": {"hidden": f, "guard": g},
     "jobs": {"readout": {"created", "settings", "raw", "results"}, ...}}

The **fingerprint** is the SHA-256 of the implementation, the profile's *physical* options
(:data:`NON_PHYSICAL_OPTIONS` are left out: seeds, shot counts, threads, the record pointer
itself, and an Aer device's drift factors) and the device's structure (qubits, coupling,
instruction names: not its drifting error numbers, which are what a calibration measures).
A record whose fingerprint, implementation or library versions (major.minor of the packages
that simulate or drive the backend) differ from the backend's is *stale* and refused with a
message naming the difference, unless forced.

Loading never executes anything: strict JSON (NaN and Infinity refused), bounded size, then a
schema walk that checks every number (finite, probabilities in [0, 1], confusion columns summing
to 1, qubit indices in range, edges in the coupling map).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

from qnm_hw.core.atomic import dumps_json, read_regular, write_json_atomic
from qnm_hw.core.errors import ConfigError, FileFormatError
from qnm_hw.core.parsing import loads_json
from qnm_hw.core.provenance import library_versions, utc_now

if TYPE_CHECKING:
    from qnm_hw.core.registry import Backend

RECORD_FORMAT = "qnm-hw-calibration-record"
RECORD_VERSION = 1
MAX_RECORD_BYTES = 8 * 1024 * 1024
MAX_QUBITS = 1024
MITIGATION_STRATEGIES = ("raw", "readout", "m3", "zne", "readout+zne", "m3+zne")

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


def shipped_records_dir() -> Path:
    """The reference records shipped with the package (``calibration/records/``)."""
    return Path(str(resources.files("qnm_hw") / "calibration_data" / "records"))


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


def new_record(backend: Backend) -> dict[str, Any]:
    """An empty record for ``backend`` (identity, versions, no jobs yet)."""
    return {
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


# ------------------------------------------------------------------------------ validation
def _fail(where: str, what: str) -> FileFormatError:
    return FileFormatError(
        f"calibration record {where}: {what}; re-run `qnm-hw calibrate` to write a valid one"
    )


def _num(v: Any, where: str, what: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise _fail(where, f"{what} must be a number, got {type(v).__name__}")
    x = float(v)
    if not math.isfinite(x) or x < lo or x > hi:
        raise _fail(where, f"{what} = {v!r} is outside [{lo}, {hi}]")
    return x


def _prob(v: Any, where: str, what: str) -> float:
    return _num(v, where, what, 0.0, 1.0)


def _list(v: Any, n: int | None, where: str, what: str) -> list:
    if not isinstance(v, list) or (n is not None and len(v) != n):
        size = f" of length {n}" if n is not None else ""
        raise _fail(where, f"{what} must be a list{size}")
    return v


def _matrix(m: Any, d: int, where: str, what: str) -> None:
    rows = _list(m, d, where, what)
    for r in rows:
        for x in _list(r, d, where, what):
            _prob(x, where, what)
    for j in range(d):
        col = sum(float(rows[i][j]) for i in range(d))
        if abs(col - 1.0) > 1e-6:
            raise _fail(
                where, f"{what} column {j} sums to {col:.6g}, not 1 (M[i][j] = P(read i | prep j))"
            )


def _edge_key(key: str, n: int, edges: set[tuple[int, int]], where: str) -> None:
    m = re.fullmatch(r"(\d+)-(\d+)", key)
    if not m:
        raise _fail(where, f"edge key {key!r} must look like 'a-b'")
    a, b = int(m.group(1)), int(m.group(2))
    if a >= n or b >= n or tuple(sorted((a, b))) not in edges:
        raise _fail(where, f"edge {key} is not in the coupling map")


def _check_quantum(rec: dict[str, Any], where: str) -> None:
    n = rec.get("num_qubits")
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_QUBITS:
        raise _fail(where, f"num_qubits must be an integer in 1..{MAX_QUBITS}")
    edges = set()
    for e in _list(rec.get("coupling_map"), None, where, "coupling_map"):
        pair = _list(e, 2, where, "a coupling_map entry")
        if not all(isinstance(q, int) and not isinstance(q, bool) and 0 <= q < n for q in pair):
            raise _fail(where, f"coupling_map entry {e!r} names a qubit outside 0..{n - 1}")
        edges.add(tuple(sorted(pair)))
    for q, m in enumerate(_list(rec.get("readout_confusion"), n, where, "readout_confusion")):
        _matrix(m, 2, where, f"readout_confusion[{q}]")
    if "readout_qubits" in rec:
        qs = _list(rec["readout_qubits"], None, where, "readout_qubits")
        if len(set(map(str, qs))) != len(qs) or not all(
            isinstance(q, int) and not isinstance(q, bool) and 0 <= q < n for q in qs
        ):
            raise _fail(where, f"readout_qubits must be distinct qubit indices in 0..{n - 1}")
    for name, table in _dict(rec.get("gate_errors", {}), where, "gate_errors").items():
        if isinstance(table, list):
            for q, e in enumerate(_list(table, n, where, f"gate_errors.{name}")):
                _prob(e, where, f"gate_errors.{name}[{q}]")
        elif isinstance(table, dict):
            for key, e in table.items():
                _edge_key(key, n, edges, where)
                _prob(e, where, f"gate_errors.{name}[{key}]")
        else:
            raise _fail(where, f"gate_errors.{name} must be a list or an edge table")
    for name, d in _dict(rec.get("gate_durations", {}), where, "gate_durations").items():
        _num(d, where, f"gate_durations.{name}", 0.0, 1.0)
    for key in ("t1", "t2"):
        if key in rec:
            for q, t in enumerate(_list(rec[key], n, where, key)):
                _num(t, where, f"{key}[{q}]", 1e-12, 1e3)
    for c in _list(rec.get("correlated_readout", []), None, where, "correlated_readout"):
        qubits = _list(
            _dict(c, where, "correlated_readout entry").get("qubits"),
            None,
            where,
            "correlated_readout qubits",
        )
        if (
            not 1 <= len(qubits) <= 6
            # types first: set() of a hostile entry (a dict) would raise, not refuse
            or not all(
                isinstance(q, int) and not isinstance(q, bool) and 0 <= q < n for q in qubits
            )
            or len(set(qubits)) != len(qubits)
        ):
            raise _fail(where, "correlated_readout qubits must be 1..6 distinct qubit indices")
        _matrix(c.get("matrix"), 2 ** len(qubits), where, "correlated_readout matrix")


def _dict(v: Any, where: str, what: str) -> dict:
    if not isinstance(v, dict):
        raise _fail(where, f"{what} must be a JSON object")
    return v


def _check_mitigation(job: dict[str, Any], where: str) -> None:
    results = _dict(job.get("results"), where, "jobs.mitigation.results")
    budgets = _list(results.get("budgets"), None, where, "mitigation budgets")
    if not budgets:
        raise _fail(where, "the mitigation job has no shot budgets")
    _dict(_dict(job.get("settings", {}), where, "settings").get("zne", {}), where, "zne")
    for b in budgets:
        b = _dict(b, where, "a mitigation budget")
        _num(b.get("shots"), where, "budget shots", 1, 1e9)
        rec = _list(b.get("recommended"), None, where, "recommended")
        if not all(isinstance(r, str) for r in rec):
            raise _fail(where, "recommended must be a list of technique names, such as ['zne']")
        if "+".join(rec or ["raw"]) not in MITIGATION_STRATEGIES:
            raise _fail(where, f"recommended {rec!r} is not one of {MITIGATION_STRATEGIES}")
        for name, s in _dict(b.get("strategies"), where, "strategies").items():
            if name not in MITIGATION_STRATEGIES:
                raise _fail(where, f"unknown mitigation strategy {name!r}")
            for key in ("rmse", "bias", "variance"):
                _num(_dict(s, where, name).get(key), where, f"{name}.{key}", 0.0, 1e6)


def _check_neuro(rec: dict[str, Any], where: str) -> None:
    for k, v in _dict(rec.get("scale_factors", {}), where, "scale_factors").items():
        if k not in ("hidden", "guard"):
            raise _fail(where, f"scale_factors has unknown layer {k!r} (use hidden, guard)")
        _num(v, where, f"scale_factors.{k}", 1e-3, 1e3)
    for k, v in _dict(rec.get("scales", {}), where, "scales").items():
        if k not in ("hidden", "guard"):
            raise _fail(where, f"scales has unknown layer {k!r} (use hidden, guard)")
        _num(v, where, f"scales.{k}", 1e-6, 1e9)


def validate_record(rec: Any, where: str = "(in memory)") -> dict[str, Any]:
    """Check a record's schema and every value; return it, or raise FileFormatError."""
    rec = _dict(rec, where, "the record")
    if rec.get("format") != RECORD_FORMAT:
        raise _fail(where, f"is not a calibration record (format must be {RECORD_FORMAT!r})")
    if rec.get("format_version") != RECORD_VERSION:
        raise _fail(
            where,
            f"format version {rec.get('format_version')!r} is unknown (this build reads "
            f"version {RECORD_VERSION})",
        )
    for key in ("kind", "backend", "implementation", "fingerprint", "created"):
        if not isinstance(rec.get(key), str) or not rec[key]:
            raise _fail(where, f"needs a non-empty string {key!r}")
    if rec["kind"] not in ("quantum", "neuromorphic"):
        raise _fail(where, f"kind must be quantum or neuromorphic, got {rec['kind']!r}")
    if not re.fullmatch(r"[0-9a-f]{64}", rec["fingerprint"]):
        raise _fail(where, "fingerprint must be 64 hex digits")
    versions = _dict(rec.get("versions"), where, "versions")
    if not all(isinstance(v, str) for v in versions.values()):
        raise _fail(where, "versions must map package names to version strings")
    jobs = _dict(rec.get("jobs", {}), where, "jobs")
    if rec["kind"] == "quantum":
        _check_quantum(rec, where)
        if "mitigation" in jobs:
            _check_mitigation(_dict(jobs["mitigation"], where, "jobs.mitigation"), where)
    else:
        _check_neuro(rec, where)
    return rec


def read_record(path: str | Path) -> dict[str, Any]:
    """Read and validate a record file (no identity check; see :func:`load_record`)."""
    p = Path(path)
    if not os.path.lexists(p):
        raise ConfigError(
            f"calibration record {p} does not exist; write it with `qnm-hw calibrate`"
        )
    raw = read_regular(p, MAX_RECORD_BYTES, "calibration record")
    return validate_record(loads_json(raw, f"calibration record {p}"), str(p))


def staleness(rec: dict[str, Any], backend: Backend) -> str | None:
    """Why ``rec`` does not describe ``backend`` (None if it does)."""
    if rec["kind"] != backend.kind:
        return f"it is a {rec['kind']} record and {backend.name} a {backend.kind} backend"
    impl = backend.profile.implementation
    if rec["implementation"] != impl:
        return f"it was measured on implementation {rec['implementation']!r}, not {impl!r}"
    fp = fingerprint(backend)
    if rec["fingerprint"] != fp:
        old = rec.get("fingerprint_inputs", {})
        new = fingerprint_inputs(backend)
        diff = sorted(
            k
            for k in set(old) | set(new)
            if json.dumps(old.get(k), sort_keys=True) != json.dumps(new.get(k), sort_keys=True)
        )
        return (
            f"it was measured on backend {rec['backend']!r} with fingerprint "
            f"{rec['fingerprint'][:12]} and {backend.name!r} has {fp[:12]} "
            f"(differs in: {', '.join(diff) or 'unknown'})"
        )
    now = library_versions()
    for pkg in VERSION_PACKAGES.get(impl, ()):
        was, cur = rec["versions"].get(pkg), now.get(pkg)
        if was is None or cur is None or _major_minor(was) != _major_minor(cur):
            return f"it was measured with {pkg} {was}, and {cur} is installed"
    return None


def load_record(
    path: str | Path, backend: Backend | None = None, *, force: bool = False
) -> dict[str, Any]:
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
            raise ConfigError(
                f"calibration record {path} is stale for backend {backend.name!r}: {why}; re-run "
                f"`qnm-hw calibrate --{'quantum' if backend.kind == 'quantum' else 'neuro'} "
                f"{backend.name}`, or accept it anyway with --force "
                "(profile option accept_stale_calibration = true)"
            )
    return rec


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


def write_record(path: str | Path, rec: dict[str, Any]) -> Path:
    """Validate and write a record atomically (temp file, fsync, rename)."""
    validate_record(json.loads(dumps_json(rec)), str(path))
    return write_json_atomic(path, rec)
