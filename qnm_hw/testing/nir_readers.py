"""Outside NIR readers (snnTorch, Norse, Rockpool, Sinabs), each in its own environment.

Each reader runs a bundle's ``network.nir`` with its own NIR import in a virtual environment of
its own (``make nir-readers`` creates them from ``tests/nir_readers/requirements-READER.txt``
under ``$QNM_HW_NIR_READERS``, default ``.nir-readers/`` in the repository), as a subprocess
running :mod:`qnm_hw.testing.nir_readers_decide`, which imports nothing of qnm-hw. Used by
``tests/evaluation/port/test_bundle_nir_readers.py`` and ``bench/nir_readers.py``.
"""

from __future__ import annotations

import os
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
DECIDE = Path(__file__).with_name("nir_readers_decide.py")


@dataclass(frozen=True)
class Reader:
    """One outside reader: its version, the export flavour and the profile it reproduces."""

    name: str
    library: str
    flavour: str
    profile: str


#: The profile whose networks each reader's integration reproduces (docs/nir-readers.md).
READERS = {
    r.name: r
    for r in (
        Reader("snntorch", "snnTorch 1.0.0", "snntorch", "nir-portable-zero"),
        Reader("norse", "Norse 1.1.0", "norse", "nir-portable-zero"),
        Reader("rockpool", "Rockpool 3.1.0", "rockpool", "nir-portable"),
        Reader("sinabs", "Sinabs 3.1.3", "sinabs", "nir-portable"),
    )
}


def readers_dir() -> Path:
    """Where the readers' environments are: ``$QNM_HW_NIR_READERS`` or ``.nir-readers/``."""
    return Path(os.environ.get("QNM_HW_NIR_READERS", ROOT / ".nir-readers"))


def reader_python(name: str) -> Path | None:
    """The reader's environment's python, or None where ``make nir-readers`` has not run."""
    python = readers_dir() / name / "bin" / "python"
    return python if python.exists() else None


def reader_decisions(name: str, network: Path, x: np.ndarray, timeout: float = 600) -> np.ndarray:
    """Decisions of reader ``name`` on inputs ``x [n, n_in]`` from the NIR file ``network``.

    Raises:
        FileNotFoundError: the reader's environment does not exist (``make nir-readers``).
        RuntimeError: the reader failed (its stderr's tail in the message).
    """
    python = reader_python(name)
    if python is None:
        raise FileNotFoundError(f"no {name} environment under {readers_dir()}: make nir-readers")
    with tempfile.TemporaryDirectory(prefix=f"nir-{name}-") as tmp:
        obs, out = Path(tmp) / "obs.npy", Path(tmp) / "out.npy"
        np.save(obs, np.asarray(x, dtype=np.float32))
        proc = subprocess.run(
            [str(python), str(DECIDE), name, str(network), str(obs), str(out)],
            capture_output=True,
            text=True,
            timeout=timeout,
            stdin=subprocess.DEVNULL,
            env={**os.environ, "PYTHONPATH": "", "OMP_NUM_THREADS": "1"},
        )
        if proc.returncode != 0:
            raise RuntimeError(f"{name} failed on {network}: {proc.stderr[-2000:]}")
        return np.load(out)
