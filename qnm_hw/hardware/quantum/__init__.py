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
from qnm_hw.hardware.record_schema import QuantumRecord
from qnm_hw.hardware.records import choose_record, open_record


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
        calibration: A calibration record to apply (before the user's and the profile's).
        use_profile_calibration: Apply the user's record of the profile, else the one the
            profile names (:func:`qnm_hw.hardware.records.choose_record`; False: the device as
            it reports itself, which is what a calibration job measures).

    The record is read, checked and applied once, here; ``backend.calibration`` says which.

    Raises:
        ConfigError: unknown or malformed profile, not a quantum one, or a missing or stale
            record (unless the profile sets ``accept_stale_calibration``).
        FileFormatError: a corrupt record.
        BackendUnavailable: it cannot run here (the message says what is missing).
    """
    backend = create_backend(name_or_path, "quantum")
    assert isinstance(backend, QuantumBackend)
    from_profile = use_profile_calibration and not isinstance(name_or_path, QuantumBackend)
    choice = choose_record(
        backend.profile,
        calibration,
        backend.options.calibration if from_profile else None,
        user=from_profile and isinstance(name_or_path, str | os.PathLike),
    )
    if choice is not None:
        force = backend.options.accept_stale_calibration
        record, source = open_record(choice, backend, force=force)
        assert isinstance(record, QuantumRecord)  # open_record refuses the other kind
        backend.apply_record(record, source)
    return backend


__all__ = ["CompiledCircuit", "HardwareTruth", "QuantumBackend", "QuantumOptions", "load_backend"]
