"""Neuromorphic module: one spiking Q-network description, many simulators, NIR export.

* :class:`NetworkSpec` (``spec.py``) — the network every backend runs; :func:`default_guard`.
* :func:`load_backend` — a neuromorphic backend by profile name (``torch-lif``, ``nengo-cpu``,
  ``loihi-emu``, ``loihi``) or path; ``backend.build(spec, n_agents).decide(inputs)``.
* ``learner.py`` — :class:`SpikingQNetwork` and :class:`SpikingDQN` (surrogate-gradient BPTT).
* ``nir_io.py`` — NIR export/import; ``energy.py`` — energy-per-decision model.
"""

from __future__ import annotations

import os

from qnm_hw.hardware.neuromorphic.backend import Decision, NeuromorphicBackend, Runner
from qnm_hw.hardware.neuromorphic.spec import GuardSpec, NetworkSpec, default_guard


def load_backend(name_or_path: str | os.PathLike[str]) -> NeuromorphicBackend:
    """The neuromorphic backend of a profile (name or path to a TOML file).

    Raises:
        ConfigError: unknown or malformed profile, or not a neuromorphic one.
        BackendUnavailable: it cannot run here (the message names what is missing).
    """
    from qnm_hw.core.registry import create_backend

    backend = create_backend(name_or_path, "neuromorphic")
    assert isinstance(backend, NeuromorphicBackend)
    return backend


__all__ = [
    "Decision",
    "GuardSpec",
    "NetworkSpec",
    "NeuromorphicBackend",
    "Runner",
    "default_guard",
    "load_backend",
]
