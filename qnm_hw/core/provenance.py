"""Provenance: the library versions and the timestamp that every written artefact records.

Calibration records, policy bundles and port reports carry them, so a reader can tell what
produced a file and when, and refuse it when the packages that produced it differ.
"""

from __future__ import annotations

import datetime as _dt
from importlib import metadata

_ALL_PACKAGES = (
    "qnm-hw",
    "numpy",
    "qiskit",
    "qiskit-aer",
    "qiskit-ibm-runtime",
    "nengo",
    "nengo-loihi",
    "torch",
)


def library_versions() -> dict[str, str]:
    """Installed versions of the packages a record may depend on."""
    out = {}
    for name in _ALL_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def utc_now() -> str:
    """ISO-8601 UTC timestamp, seconds precision."""
    return _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()
