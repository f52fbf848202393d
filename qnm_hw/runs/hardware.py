"""What a run executed on: each backend, the calibration record it applied, mitigation, layout.

Written into every session of a run's ``provenance.json`` (``"hardware"``) and printed as one
line when the run starts, so a result names the record it was measured with (path and SHA-256
of its bytes; :func:`qnm_hw.hardware.records.choose_record` says why that one), what
``mitigation = "auto"`` resolved to, and where the planner's circuit was laid out::

    {"quantum": {"backend": "aer-noisy",
                 "record": {"path": ..., "sha256": ..., "origin": "user", "created": ...},
                 "mitigation": {"setting": "auto", "resolved": "readout"},
                 "layout": {"initial_layout": [0, 1, 2, 3, 4, 5], "optimization_level": 3,
                            "seed_transpiler": 1234, "depth": 31, ...}},
     "neuromorphic": {"backend": "nengo-cpu", "record": null, "takes_records": false}}

The backends and the algorithm's own notes on them come from the algorithm
(:meth:`~qnm_hw.algorithms.base.Algorithm.backends`, ``hardware_notes``); the library versions
and the commit sit beside them in the same session (:func:`qnm_hw.core.provenance.
run_provenance`).
"""

from __future__ import annotations

from typing import Any

from qnm_hw.algorithms.base import Algorithm
from qnm_hw.hardware.neuromorphic import NeuromorphicBackend
from qnm_hw.hardware.quantum import QuantumBackend


def _record(backend: Any) -> dict[str, str] | None:
    """The applied record's source (a quantum or neuromorphic backend's ``calibration``)."""
    assert isinstance(backend, QuantumBackend | NeuromorphicBackend)
    source = backend.calibration
    return None if source is None else source.as_json()


def hardware_provenance(algo: Algorithm) -> dict[str, Any]:
    """Per backend kind the algorithm uses: the profile, the record it applied, its notes."""
    notes = algo.hardware_notes()
    out: dict[str, Any] = {}
    for kind, backend in algo.backends().items():
        entry: dict[str, Any] = {"backend": backend.name, "record": _record(backend)}
        if isinstance(backend, NeuromorphicBackend):
            entry["takes_records"] = backend.takes_records
        out[kind] = {**entry, **notes.get(kind, {})}
    return out


def changed_records(sessions: list[dict[str, Any]]) -> list[str]:
    """Why a resumed session differs from the one before it in its records (one line each).

    A run resumes identical to an uninterrupted one only on the same records; a record
    re-measured in between (``qnm-hw calibrate`` extends the user's record in place) is used
    from now on, and this says so.
    """
    if len(sessions) < 2 or "hardware" not in sessions[-2]:
        return []  # a first session, or one before runs recorded their hardware
    before, now = sessions[-2].get("hardware", {}), sessions[-1].get("hardware", {})
    out = []
    for kind, entry in now.items():
        old = (before.get(kind) or {}).get("record") or {}
        new = entry.get("record") or {}
        if old.get("sha256") != new.get("sha256"):
            was = f"{old['path']} (sha256 {old['sha256'][:12]})" if old else "none"
            out.append(
                f"the {kind} backend's calibration record changed since the last session (was "
                f"{was}): the resumed run continues with the new one, so it is not identical "
                "to an uninterrupted run"
            )
    return out


def hardware_line(hardware: dict[str, Any]) -> str:
    """The one line a run prints of :func:`hardware_provenance`."""
    if not hardware:
        return "hardware: none (this algorithm runs on no quantum or neuromorphic backend)"
    parts = []
    for kind, e in sorted(hardware.items(), key=lambda kv: kv[0] != "quantum"):
        rec = e.get("record")
        said = [
            f"record {rec['path']} ({rec['origin']}, sha256 {rec['sha256'][:12]})"
            if rec
            else "no record"
        ]
        if "mitigation" in e:
            m = e["mitigation"]
            setting = m["setting"] if isinstance(m["setting"], str) else "+".join(m["setting"])
            said.append(f"mitigation {setting or 'none'} -> {m['resolved']}")
        if "layout" in e:
            said.append(f"layout {e['layout']['initial_layout']}")
        parts.append(f"{kind} {e['backend']}: {', '.join(said)}")
    return "hardware: " + "; ".join(parts)
