"""Quantum backends and the quantum planner.

* :func:`load_backend` -> :class:`QuantumBackend` (profiles ``aer-statevector``, ``aer-noisy``,
  ``ibm-runtime`` in ``backends/``).
* :mod:`.plans`: the 64 latent plans, their meaning, features and costs.
* :mod:`.ansatz`, :mod:`.statevector`: the QAOA / VQC circuits and the exact batched engine.
* :mod:`.planner`: :class:`QAOAPlanner` (and the VQC variant) with parameter-shift and autograd
  training.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

from qnm_hw.hardware.quantum.backend import CompiledCircuit, QuantumBackend, QuantumOptions

if TYPE_CHECKING:
    from qnm_hw.agent.planner import QAOAPlanner, make_planner


def load_backend(name_or_path: str | os.PathLike[str]) -> QuantumBackend:
    """Build the quantum backend of a profile name (``backends/<name>.toml``) or TOML path.

    Raises:
        ConfigError: unknown or malformed profile, or not a quantum one.
        BackendUnavailable: it cannot run here (the message says what is missing).
    """
    from qnm_hw.core.registry import create_backend

    backend = create_backend(name_or_path, "quantum")
    assert isinstance(backend, QuantumBackend)
    return backend


def __getattr__(name: str):
    if name in ("QAOAPlanner", "make_planner", "VQCPlanner"):
        from qnm_hw.agent import planner

        return getattr(planner, name)
    raise AttributeError(name)


__all__ = [
    "CompiledCircuit",
    "QAOAPlanner",
    "QuantumBackend",
    "QuantumOptions",
    "load_backend",
    "make_planner",
]
