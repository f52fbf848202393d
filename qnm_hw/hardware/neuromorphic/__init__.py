"""Neuromorphic module: one spiking Q-network description, many simulators, NIR export.

* :class:`NetworkSpec` (``spec.py``) — the network every backend runs, with its guard
  population (:class:`GuardSpec`; the forest guard is built in :mod:`qnm_hw.spiking.guard`).
* :func:`load_backend` — a neuromorphic backend by profile name (``torch-lif``, ``nengo-cpu``,
  ``loihi-emu``, ``loihi``) or path; ``backend.build(spec, n_agents).decide(inputs)``.
* ``nir_io.py`` — NIR export/import; ``energy.py`` — energy-per-decision model.
"""

from __future__ import annotations

import os

from qnm_hw.core.errors import ConfigError
from qnm_hw.core.registry import Backend, BackendLike, create_backend, load_profile, resolve
from qnm_hw.hardware.neuromorphic.backend import (
    Decision,
    NeuromorphicBackend,
    RecordOptions,
    Runner,
)
from qnm_hw.hardware.neuromorphic.dynamics import Dynamics
from qnm_hw.hardware.neuromorphic.spec import GuardSpec, NetworkSpec
from qnm_hw.hardware.record_schema import NeuroRecord
from qnm_hw.hardware.records import choose_record, open_record


def load_backend(
    name_or_path: BackendLike, *, use_profile_calibration: bool = True
) -> NeuromorphicBackend:
    """The neuromorphic backend of a profile (name or path to a TOML file).

    A :class:`NeuromorphicBackend` instance is returned as it is, a subclass built with its
    default options (:func:`qnm_hw.core.registry.create_backend`). A backend that takes
    records (:attr:`~NeuromorphicBackend.takes_records`) gets the one
    :func:`qnm_hw.hardware.records.choose_record` chooses (the user's record of the profile,
    else the profile's ``calibration``), read, checked and applied once, here.

    Args:
        name_or_path: Profile name or path, or a backend instance or subclass.
        use_profile_calibration: Apply that record (False: the mapping uncalibrated, which is
            what a calibration job measures).

    Raises:
        ConfigError: unknown or malformed profile, not a neuromorphic one, or a missing or
            stale record (unless the profile sets ``accept_stale_calibration``).
        FileFormatError: a corrupt record.
        BackendUnavailable: it cannot run here (the message names what is missing).
    """
    backend = create_backend(name_or_path, "neuromorphic")
    assert isinstance(backend, NeuromorphicBackend)
    if use_profile_calibration:
        _apply_chosen_record(backend, name_or_path)
    return backend


def _apply_chosen_record(backend: NeuromorphicBackend, given: BackendLike) -> None:
    """Apply the record :func:`~qnm_hw.hardware.records.choose_record` picks, if it takes one.

    An instance stays as it is and a class gets its defaults; a profile object gets its own
    ``calibration``; a profile name or path also the user's record of that profile.
    """
    if not backend.takes_records or isinstance(given, Backend | type):
        return
    opts = backend.options
    assert isinstance(opts, RecordOptions)  # what takes_records promises
    user = isinstance(given, str | os.PathLike)
    choice = choose_record(backend.profile, None, opts.calibration, user=user)
    if choice is not None:
        record, source = open_record(choice, backend, force=opts.accept_stale_calibration)
        assert isinstance(record, NeuroRecord)  # open_record refuses the other kind
        backend.apply_record(record, source)


def declared_dynamics(name_or_path: str) -> Dynamics:
    """The dynamics a neuromorphic profile declares, without checking it can run here.

    What a network trained on that profile was trained through: reading a trained policy
    (export) needs it on a machine that may lack the profile's simulator or chip. The record
    a run of it would apply is applied (:func:`load_backend`'s choice), so the dynamics are the
    calibrated mapping's.

    Raises:
        ConfigError: unknown or malformed profile, or not a neuromorphic one.
    """
    profile = load_profile(name_or_path)
    if profile.kind != "neuromorphic":
        raise ConfigError(f"backend {profile.name!r} is a {profile.kind} backend, not neuromorphic")
    cls, options = resolve(profile)
    backend = cls(profile, options)
    assert isinstance(backend, NeuromorphicBackend)
    _apply_chosen_record(backend, name_or_path)
    return backend.dynamics()


__all__ = [
    "Decision",
    "GuardSpec",
    "NetworkSpec",
    "NeuromorphicBackend",
    "Runner",
    "declared_dynamics",
    "load_backend",
]
