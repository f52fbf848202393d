"""Provenance: the library versions and the timestamp that every written artefact records.

Calibration records, policy bundles and port reports carry them, so a reader can tell what
produced a file and when, and refuse it when the packages that produced it differ. Runs also
record the source commit and a hash of their config (:func:`run_provenance`), so a comparison
can flag a row trained on another commit (issue 33's protocol).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

#: The source tree qnm_hw runs from (a git checkout, or site-packages for a wheel).
_SOURCE_ROOT = Path(__file__).resolve().parents[2]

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


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", "-C", str(_SOURCE_ROOT), *args],
            capture_output=True,
            text=True,
            timeout=20,
            stdin=subprocess.DEVNULL,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


def source_commit() -> dict[str, Any]:
    """``{"commit", "commit_dirty"}`` of the qnm_hw source that runs; None where not a checkout.

    Dirty means tracked files differ from the commit (untracked files, e.g. run folders, do not
    count).
    """
    top = _git("rev-parse", "--show-toplevel")  # a wheel inside some other repository: no
    sha = _git("rev-parse", "HEAD")
    if top is None or sha is None or Path(top.strip()).resolve() != _SOURCE_ROOT:
        return {"commit": None, "commit_dirty": None}
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {"commit": sha.strip(), "commit_dirty": None if status is None else bool(status.strip())}


def config_sha256(table: dict[str, Any]) -> str:
    """sha256 of a resolved run config as canonical JSON (sorted keys), without ``out``."""
    data = {k: v for k, v in table.items() if k != "out"}
    return hashlib.sha256(
        json.dumps(data, sort_keys=True, separators=(",", ":")).encode()
    ).hexdigest()


def run_provenance(table: dict[str, Any]) -> dict[str, Any]:
    """What a run records of its making: commit, library versions, config hash, time."""
    return {
        **source_commit(),
        "library_versions": library_versions(),
        "config_sha256": config_sha256(table),
        "utc": utc_now(),
    }
