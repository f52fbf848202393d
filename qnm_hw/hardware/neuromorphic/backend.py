"""The neuromorphic backend seam: ``backend.build(spec, n_agents) -> Runner``, ``decide``.

One interface for every simulator (Nengo's one-model-many-simulators): a backend turns a
:class:`~qnm_hw.hardware.neuromorphic.spec.NetworkSpec` into a :class:`Runner` that holds all
agents in one simulator, built once; each :meth:`Runner.decide` runs one decision window for
every agent from rest and returns a :class:`Decision`.
"""

from __future__ import annotations

import abc
import time
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pydantic
from numpy.typing import NDArray

from qnm_hw.core.errors import ConfigError, ValidationError
from qnm_hw.core.registry import Backend, BackendOptions
from qnm_hw.hardware.neuromorphic.dynamics import Dynamics, NengoLIF
from qnm_hw.hardware.neuromorphic.spec import NetworkSpec
from qnm_hw.hardware.record_schema import NeuroRecord
from qnm_hw.hardware.records import RecordSource


class NeuromorphicOptions(BackendOptions):
    """Options every neuromorphic profile may set.

    Attributes:
        dt: Override the spec's time step, s (None = the spec's).
        steps_per_decision: Override the spec's steps per decision (None = the spec's).
        seed: Seed for any randomness of the simulator (the networks here are deterministic).
    """

    dt: float | None = pydantic.Field(default=None, gt=0, le=0.1)
    steps_per_decision: int | None = pydantic.Field(default=None, ge=1, le=100_000)
    seed: int = 0


class RecordOptions(NeuromorphicOptions):
    """The options of a neuromorphic backend a calibration record tunes.

    Attributes:
        calibration: The profile's record (``qnm-hw calibrate --neuro``); the user's own record
            of the profile comes before it (:func:`qnm_hw.hardware.records.choose_record`). A
            relative path is looked up next to the profile, then in the shipped records.
        accept_stale_calibration: Use the record even if measured on another fingerprint or
            library version (otherwise refused).
    """

    calibration: str | None = None
    accept_stale_calibration: bool = False


@dataclass(frozen=True)
class Decision:
    """One decision of every agent.

    Attributes:
        q_values: ``[n, n_actions]`` float32, :meth:`NetworkSpec.decode` of the counts.
        spike_counts: ``[n, n_actions]`` int32 output spikes over the window per action
            (each readout group's sum, :meth:`NetworkSpec.action_counts`).
        actions: ``[n]`` int64 argmax of q_values (ties -> lowest index).
        latency_ms: Wall time of the decision (inputs in -> decision out), ms.
        spike_entropy: ``[n]`` entropy (bits) of the output spike distribution
            ``counts / counts.sum()``; ``log2(n_actions)`` (maximal uncertainty) when silent.
        confidence: ``[n]`` output spike margin ``(c1 - c2) / (c1 + c2)`` of the two largest
            counts, in [0, 1]; 0 when silent.
        margin: ``[n]`` Q margin between the best and second-best action.
        rates_hz: ``[n, n_actions]`` mean spike rate of each action's neurons, Hz.
        hidden_spikes: ``[n]`` hidden-layer spikes in the window (for the energy model).
        guard_spikes: ``[n]`` guard spikes in the window.
        hidden_raster: ``[n, steps, n_hidden]`` uint8 hidden spikes, when requested.
        backend: Name of the backend profile that decided.
    """

    q_values: NDArray[Any]
    spike_counts: NDArray[Any]
    actions: NDArray[Any]
    latency_ms: float
    spike_entropy: NDArray[Any]
    confidence: NDArray[Any]
    margin: NDArray[Any]
    rates_hz: NDArray[Any]
    hidden_spikes: NDArray[Any]
    guard_spikes: NDArray[Any]
    hidden_raster: NDArray[Any] | None = None
    backend: str = ""


def make_decision(
    spec: NetworkSpec,
    counts: NDArray[Any],
    hidden_spikes: NDArray[Any],
    guard_spikes: NDArray[Any],
    t0: float,
    raster: NDArray[Any] | None = None,
    backend: str = "",
) -> Decision:
    """Decode output spike counts ``[n, n_out]`` into a :class:`Decision` (every backend)."""
    raw = np.asarray(np.rint(counts), dtype=np.int32)
    q = spec.decode(raw)
    counts = spec.action_counts(raw).astype(np.int32)
    actions = np.argmax(q, axis=1).astype(np.int64)
    total = counts.sum(axis=1, keepdims=True).astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        p = np.where(total > 0, counts / np.maximum(total, 1), 0.0)
        plogp = np.where(p > 0, p * np.log2(np.where(p > 0, p, 1.0)), 0.0)
    entropy = np.where(total[:, 0] > 0, -plogp.sum(axis=1), np.log2(spec.n_actions))
    top = np.sort(counts, axis=1)[:, ::-1].astype(np.float64)
    c1 = top[:, 0]
    c2 = top[:, 1] if top.shape[1] > 1 else np.zeros_like(c1)
    confidence = np.where(c1 > 0, (c1 - c2) / np.maximum(c1 + c2, 1), 0.0)
    qs = np.sort(q, axis=1)[:, ::-1]
    margin = qs[:, 0] - (qs[:, 1] if qs.shape[1] > 1 else qs[:, 0])
    latency = (time.perf_counter() - t0) * 1e3
    return Decision(
        q_values=q,
        spike_counts=counts,
        actions=actions,
        latency_ms=latency,
        spike_entropy=entropy.astype(np.float32),
        confidence=confidence.astype(np.float32),
        margin=margin.astype(np.float32),
        rates_hz=(counts / (spec.window_s * spec.population)).astype(np.float32),
        hidden_spikes=np.asarray(np.rint(hidden_spikes), dtype=np.int64),
        guard_spikes=np.asarray(np.rint(guard_spikes), dtype=np.int64),
        hidden_raster=raster,
        backend=backend,
    )


class Runner(abc.ABC):
    """A built network of ``n_agents`` agents in one simulator.

    Subclasses implement :meth:`_run` (one window from rest) and may override
    :meth:`update_weights` with something cheaper than a rebuild.

    Attributes:
        cheap_weight_sync: Whether :meth:`update_weights` is cheap enough to call after every
            learner update (a trainer syncs a rebuild-only runner once per episode instead).
    """

    cheap_weight_sync: ClassVar[bool] = True

    def __init__(self, spec: NetworkSpec, n_agents: int, backend: str) -> None:
        self.spec = spec
        self.n_agents = n_agents
        self.backend = backend
        self.closed = False

    def decide(self, inputs: NDArray[Any], *, raster: bool = False) -> Decision:
        """Run one decision window for every agent; inputs float32 ``[n_agents, n_in]``."""
        if self.closed:
            raise ValidationError(f"{self.backend} runner is closed; build a new one")
        t0 = time.perf_counter()
        x = self.spec.check_inputs(inputs, self.n_agents)
        counts, hidden, guard, hr = self._run(x, raster)
        return make_decision(self.spec, counts, hidden, guard, t0, hr, self.backend)

    @abc.abstractmethod
    def _run(
        self, x: NDArray[Any], raster: bool
    ) -> tuple[NDArray[Any], NDArray[Any], NDArray[Any], NDArray[Any] | None]:
        """Return ``(out_counts [n, O], hidden_spikes [n], guard_spikes [n], raster | None)``."""

    def _check_same_shape(self, spec: NetworkSpec) -> NetworkSpec:
        spec = spec.replace().validate()
        old, new = self.spec, spec

        def key(s: NetworkSpec) -> tuple[Any, ...]:
            sizes = (s.n_in, s.n_hidden, s.n_out, s.n_guard, s.population, s.value_group)
            return sizes + (s.dt, s.steps, s.tau_rc, s.tau_ref, s.tau_syn, s.min_voltage)

        same = key(old) == key(new)
        if not same:
            raise ValidationError(
                "update_weights needs a spec with the same sizes and time constants; "
                "build a new runner for a different network"
            )
        return spec

    def update_weights(self, spec: NetworkSpec) -> None:
        """Take new weights, biases, gains and decoding from ``spec`` (same shapes and taus)."""
        self.spec = self._check_same_shape(spec)

    def close(self) -> None:
        """Free the simulator."""
        self.closed = True

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class NeuromorphicBackend(Backend):
    """A neuromorphic simulator or chip behind one interface.

    A backend whose mapping a calibration record tunes (the Loihi emulator's scale factors)
    sets :attr:`takes_records` and implements :meth:`apply_record`;
    :func:`qnm_hw.hardware.neuromorphic.load_backend` applies the chosen record once, when it
    builds the backend, and :attr:`calibration` says which one it applied.
    """

    kind: ClassVar[str] = "neuromorphic"
    Options: ClassVar[type[BackendOptions]] = NeuromorphicOptions
    #: The validated options (an implementation's ``Options`` model, a NeuromorphicOptions).
    options: NeuromorphicOptions
    #: Whether a calibration record changes what this backend executes (its ``Options`` are
    #: then :class:`RecordOptions`).
    takes_records: ClassVar[bool] = False

    @property
    def calibration(self) -> RecordSource | None:
        """The record applied (path, SHA-256, the rule that chose it); None: none."""
        return None

    def apply_record(self, record: NeuroRecord, source: RecordSource | None = None) -> None:
        """Use a (validated) neuromorphic record from now on.

        Raises:
            ConfigError: this backend takes no record (:attr:`takes_records` is False).
        """
        raise ConfigError(f"{self.name}: a {self.profile.implementation} backend takes no record")

    def prepare(self, spec: NetworkSpec, n_agents: int) -> NetworkSpec:
        """Validate ``spec`` and ``n_agents`` and apply the profile's dt/steps overrides."""
        if not isinstance(spec, NetworkSpec):
            raise ValidationError(f"build needs a NetworkSpec, got {type(spec).__name__}")
        if not (isinstance(n_agents, int | np.integer) and 1 <= n_agents <= 100_000):
            raise ValidationError(f"n_agents must be an integer in 1..100000, got {n_agents!r}")
        changes: dict[str, Any] = {}
        if self.options.dt is not None:
            changes["dt"] = self.options.dt
        if self.options.steps_per_decision is not None:
            changes["steps"] = self.options.steps_per_decision
        return spec.replace(**changes).validate()

    def dynamics(self) -> Dynamics:
        """The differentiable model of what this backend executes, which the learner trains.

        Nengo's LIF unless a backend declares otherwise (the Loihi emulator declares its twin).
        """
        return NengoLIF()

    @abc.abstractmethod
    def build(self, spec: NetworkSpec, n_agents: int) -> Runner:
        """Build ``n_agents`` copies of ``spec`` in one simulator."""
