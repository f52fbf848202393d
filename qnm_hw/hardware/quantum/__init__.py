"""Quantum backends: Target and calibration truth, compile, execute.

* :func:`load_backend` -> :class:`QuantumBackend` (profiles ``aer-statevector``, ``aer-noisy``,
  ``ibm-runtime`` in ``backends/``).
* :mod:`.ansatz`, :mod:`.statevector`: the QAOA / VQC circuits and the exact batched engine.
* :mod:`.targets`: the device Target with calibrated errors (noise-adaptive layout).

The planner that uses them (plans, costs, training) is the agent's: :mod:`qnm_hw.agent.planner`.
"""

from __future__ import annotations

import os

from qnm_hw.core.registry import create_backend
from qnm_hw.hardware.quantum.backend import CompiledCircuit, QuantumBackend, QuantumOptions


def load_backend(name_or_path: str | os.PathLike[str]) -> QuantumBackend:
    """Build the quantum backend of a profile name (``backends/<name>.toml``) or TOML path.

    Raises:
        ConfigError: unknown or malformed profile, or not a quantum one.
        BackendUnavailable: it cannot run here (the message says what is missing).
    """
    backend = create_backend(name_or_path, "quantum")
    assert isinstance(backend, QuantumBackend)
    return backend


__all__ = ["CompiledCircuit", "QuantumBackend", "QuantumOptions", "load_backend"]
