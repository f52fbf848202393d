"""Hardware perturbations as backend profiles of the real backends and the fault-injection kit.

A condition's quantum and neuromorphic perturbations become profiles registered in this
process (:func:`qnm_hw.core.registry.register_profile`), which the evaluated run's config then
names in place of its own; the policy builds its backends from them as it always does, so its
retries, failover and mitigation run as they would on a device that misbehaves:

* ``quantum-noise``, ``readout-drift``: the run's Aer profile with ``noise_scale`` /
  ``readout_drift`` (:class:`~qnm_hw.hardware.quantum.aer.AerOptions`): the simulated device's
  errors grow while the backend keeps reporting its calibration (readout mitigation and the
  noise-adaptive layout use the calibrated values: no recalibration). Only an Aer profile with
  a noisy device has errors to scale;
* ``quantum-outage``: the ``faulty-quantum`` implementation of the fault-injection kit around
  that profile (``outage_calls``, ``outage_period``);
* ``weight-noise``, ``neuron-dropout``, ``timing-jitter``: ``faulty-neuro`` around the run's
  neuromorphic profile (``weight_noise``, ``neuron_dropout``, ``timing_jitter``), any profile.

The fault kit is reached through the registry (its entry-point names), never imported, as any
profile reaches it. A perturbation of a backend kind the algorithm does not use is not
applicable (a dense baseline has no quantum backend), and says so.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import Any

from qnm_hw.core.config import RunConfig
from qnm_hw.core.errors import ConfigError
from qnm_hw.core.registry import load_profile, register_profile
from qnm_hw.evaluation.robustness.perturbations import Condition, PerturbationBase
from qnm_hw.hardware.records import resolve_record_path

#: Option of the faulty kit's implementations per perturbation kind.
_NEURO_OPTIONS = {
    "weight-noise": "weight_noise",
    "neuron-dropout": "neuron_dropout",
    "timing-jitter": "timing_jitter",
}
#: The base options the quantum fault wrapper copies from the profile it wraps.
_COPIED = ("shots", "seed", "optimization_level")


@dataclass(frozen=True)
class Backends:
    """The backends a condition evaluates on, or why it does not apply.

    Attributes:
        quantum: Quantum profile name to use instead of the run's (None: the run's).
        neuro: Neuromorphic profile name likewise.
        reason: Why the condition does not apply ("" when it does).
    """

    quantum: str | None = None
    neuro: str | None = None
    reason: str = ""


def _register(implementation: str, options: dict[str, Any], what: str) -> str:
    """A profile of ``implementation`` with ``options``, named after its content."""
    digest = hashlib.sha256(
        json.dumps([implementation, options], sort_keys=True).encode()
    ).hexdigest()[:12]
    name = f"robust-{digest}"
    register_profile(name, implementation, options, description=what)
    return name


def _one_seed(perts: list[PerturbationBase], kind: str) -> int:
    seeds = {p.seed for p in perts}
    if len(seeds) > 1:
        raise ConfigError(
            f"composed {kind} perturbations share one fault stream: give them one seed, "
            f"got {sorted(seeds)}"
        )
    return seeds.pop()


def quantum_profile(base: str, perts: list[PerturbationBase]) -> tuple[str | None, str]:
    """``(name, "")`` of the quantum perturbations on profile ``base``; ``(None, why)``."""
    profile = load_profile(base)
    options = dict(profile.options)
    name = base
    scale = [p.strength for p in perts if p.kind == "quantum-noise"]
    drift = [p.strength for p in perts if p.kind == "readout-drift"]
    if scale or drift:
        if profile.implementation != "aer" or options.get("device", "none") == "none":
            return None, (
                f"the quantum backend {profile.name} ({profile.implementation}, device "
                f"{options.get('device', 'none')!r}) simulates no device noise to scale; "
                "quantum-noise and readout-drift need an Aer profile with a noisy device "
                "(e.g. aer-noisy)"
            )
        if options.get("calibration"):  # the derived profile lies nowhere: a path for the record
            options["calibration"] = str(
                resolve_record_path(options["calibration"], profile.source)
            )
        options.update(
            noise_scale=scale[0] if scale else 1.0, readout_drift=drift[0] if drift else 0.0
        )
        name = _register("aer", options, f"{profile.name}, noise grown without recalibration")
    outage = [p for p in perts if p.kind == "quantum-outage"]
    if outage:
        fault = {k: options[k] for k in _COPIED if k in options}
        fault.update(
            inner=name,
            outage_calls=int(outage[0].strength),
            outage_period=outage[0].period,
            fault_seed=outage[0].seed,
        )
        name = _register("faulty-quantum", fault, f"{profile.name} with outages")
    return name, ""


def neuro_profile(base: str, perts: list[PerturbationBase]) -> str:
    """The profile of the neuromorphic perturbations around profile ``base``."""
    options: dict[str, Any] = {"inner": base, "fault_seed": _one_seed(perts, "neuromorphic")}
    for p in perts:
        value = p.strength
        options[_NEURO_OPTIONS[p.kind]] = int(value) if type(p).integer else value
    return _register("faulty-neuro", options, f"{base} with device defects")


def condition_backends(condition: Condition, config: RunConfig, kinds: tuple[str, ...]) -> Backends:
    """The backends ``condition`` runs on for an algorithm using backend ``kinds``."""
    quantum, neuro = condition.of("quantum"), condition.of("neuromorphic")
    for kind, perts in (("quantum", quantum), ("neuromorphic", neuro)):
        if perts and kind not in kinds:
            return Backends(reason=f"{config.algo} uses no {kind} backend")
    q_name = n_name = None
    if quantum:
        q_name, reason = quantum_profile(config.quantum.backend, quantum)
        if q_name is None:
            return Backends(reason=reason)
    if neuro:
        n_name = neuro_profile(config.neuro.backend, neuro)
    return Backends(q_name, n_name)
