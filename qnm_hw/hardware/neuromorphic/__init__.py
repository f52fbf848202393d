"""Neuromorphic module: one spiking Q-network description, many simulators, NIR export.

* :class:`NetworkSpec` (``spec.py``) — the network every backend runs, with its guard
  population (:class:`GuardSpec`; the forest guard is built in :mod:`qnm_hw.spiking.guard`).
* :func:`load_backend` — a neuromorphic backend by profile name (``torch-lif``, ``nengo-cpu``,
  ``loihi-emu``, ``loihi``) or path; ``backend.build(spec, n_agents).decide(inputs)``.
* ``nir_io.py`` — NIR export/import; ``energy.py`` — energy-per-decision model.
"""

from __future__ import annotations

from qnm_hw.core.errors import ConfigError
from qnm_hw.core.registry import BackendLike, create_backend, load_profile, resolve
from qnm_hw.hardware.neuromorphic.backend import Decision, NeuromorphicBackend, Runner
from qnm_hw.hardware.neuromorphic.dynamics import Dynamics
from qnm_hw.hardware.neuromorphic.spec import GuardSpec, NetworkSpec


def load_backend(name_or_path: BackendLike) -> NeuromorphicBackend:
    """The neuromorphic backend of a profile (name or path to a TOML file).

    A :class:`NeuromorphicBackend` instance is returned as it is, a subclass built with its
    default options (:func:`qnm_hw.core.registry.create_backend`).

    Raises:
        ConfigError: unknown or malformed profile, or not a neuromorphic one.
        BackendUnavailable: it cannot run here (the message names what is missing).
    """
    backend = create_backend(name_or_path, "neuromorphic")
    assert isinstance(backend, NeuromorphicBackend)
    return backend


def declared_dynamics(name_or_path: str) -> Dynamics:
    """The dynamics a neuromorphic profile declares, without checking it can run here.

    What a network trained on that profile was trained through: reading a trained policy
    (export) needs it on a machine that may lack the profile's simulator or chip.

    Raises:
        ConfigError: unknown or malformed profile, or not a neuromorphic one.
    """
    profile = load_profile(name_or_path)
    if profile.kind != "neuromorphic":
        raise ConfigError(f"backend {profile.name!r} is a {profile.kind} backend, not neuromorphic")
    cls, options = resolve(profile)
    backend = cls(profile, options)
    assert isinstance(backend, NeuromorphicBackend)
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
