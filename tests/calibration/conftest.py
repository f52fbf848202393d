"""Small devices with known noise for the calibration tests."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

#: A 4-qubit line with known, asymmetric readout confusions and no gate noise.
KNOWN_CONFUSIONS = np.array(
    [
        [[0.97, 0.06], [0.03, 0.94]],
        [[0.99, 0.02], [0.01, 0.98]],
        [[0.92, 0.15], [0.08, 0.85]],
        [[0.95, 0.05], [0.05, 0.95]],
    ]
)


def write_profile(folder: Path, name: str, kind: str, implementation: str, **options) -> Path:
    """A backend profile TOML in ``folder`` with the given options."""
    import tomli_w

    text = tomli_w.dumps(
        {
            "name": name,
            "kind": kind,
            "implementation": implementation,
            "description": "test profile",
            "options": options,
        }
    )
    path = folder / f"{name}.toml"
    path.write_text(text)
    return path


@pytest.fixture
def known_device(tmp_path):
    """(profile path, confusions) of an Aer device with known readout error only."""
    device = {
        "num_qubits": 4,
        "coupling_map": [[0, 1], [1, 2], [2, 3]],
        "readout_confusion": KNOWN_CONFUSIONS.tolist(),
        "gate_errors": {"sx": [0.0] * 4, "cx": {"0-1": 0.0, "1-2": 0.0, "2-3": 0.0}},
    }
    dev = tmp_path / "known-device.json"
    dev.write_text(json.dumps(device))
    prof = write_profile(
        tmp_path,
        "known",
        "quantum",
        "aer",
        method="density_matrix",
        device=str(dev),
        seed=5,
        max_parallel_threads=1,
    )
    return prof, KNOWN_CONFUSIONS


def write_job(folder: Path, name: str, **settings) -> Path:
    """A calibration job TOML with the given settings."""
    import tomli_w

    path = folder / f"job-{name}.toml"
    path.write_text(tomli_w.dumps({"name": name, "settings": settings}))
    return path
