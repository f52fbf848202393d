"""Quantum backends: Target and calibration truth, compile, execute.

* :func:`load_backend` -> :class:`QuantumBackend` (profiles ``aer-statevector``, ``aer-noisy``,
  ``ibm-runtime`` in ``backends/``).
* :mod:`.ansatz`, :mod:`.statevector`: the QAOA / VQC circuits and the exact batched engine.
* :mod:`.truth`: :class:`HardwareTruth`, the one object holding a backend's Target, readout
  confusions, provenance and fingerprint (a calibration record applies to it).

The planner that uses them (plans, costs, training) is the agent's: :mod:`qnm_hw.hybrid.planner`.
"""

from __future__ import annotations

import os

from qnm_hw.core.registry import BackendLike, create_backend
from qnm_hw.hardware.quantum.backend import CompiledCircuit, QuantumBackend, QuantumOptions
from qnm_hw.hardware.quantum.truth import HardwareTruth
from qnm_hw.hardware.records import load_record, resolve_record_path


def load_backend(
    name_or_path: BackendLike,
    *,
    calibration: str | os.PathLike[str] | None = None,
    use_profile_calibration: bool = True,
) -> QuantumBackend:
    """Build the quantum backend of a profile name (``backends/<name>.toml``) or TOML path.

    Args:
        name_or_path: Profile name or path; or a :class:`QuantumBackend` instance (only an
            explicit ``calibration`` is applied to it) or subclass (its default options).
        calibration: A calibration record to apply (overrides the profile's ``calibration``).
        use_profile_calibration: Apply the record the profile names (False: the device as it
            reports itself, which is what a calibration job measures).

    Raises:
        ConfigError: unknown or malformed profile, not a quantum one, or a missing or stale
            record (unless the profile sets ``accept_stale_calibration``).
        FileFormatError: a corrupt record.
        BackendUnavailable: it cannot run here (the message says what is missing).
    """
    backend = create_backend(name_or_path, "quantum")
    assert isinstance(backend, QuantumBackend)
    named = calibration
    if named is None and use_profile_calibration and not isinstance(name_or_path, QuantumBackend):
        named = backend.options.calibration
    if named:
        path = resolve_record_path(os.fspath(named), backend.profile.source)
        force = backend.options.accept_stale_calibration
        backend.apply_record(load_record(path, backend, force=force), str(path))
    return backend


__all__ = ["CompiledCircuit", "HardwareTruth", "QuantumBackend", "QuantumOptions", "load_backend"]
