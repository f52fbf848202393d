"""Fault injection: backends that wrap a real one and fail, hang or return garbage on cue.

They are ordinary implementations (entry points ``faulty-quantum`` and ``faulty-neuro``), so
a profile selects them like any backend, e.g.::

    name = "flaky-aer"
    kind = "quantum"
    implementation = "faulty-quantum"
    [options]
    inner = "aer-statevector"
    fail_rate = 0.3        # raise a RuntimeError
    hang_rate = 0.1        # sleep hang_s before answering (past the caller's timeout)
    malformed_rate = 0.1   # return NaN counts
    fault_seed = 0

Faults are drawn from their own seeded stream, one draw per call, so a run is reproducible.
Use them to check that a policy retries, fails over and finishes its episodes.

Degraded hardware, beside the failures (the robustness evaluation's hardware perturbations,
:mod:`qnm_hw.evaluation.robustness`, selects these through profiles it registers):

* quantum ``outage_calls = k``: the backend refuses k consecutive calls out of every
  ``outage_period`` (a call is one request, a retry included), without running them;
* neuromorphic ``weight_noise = s``: every hidden and output weight times ``1 + s N(0, 1)``,
  one fixed draw per device (fabrication mismatch, not noise per decision);
* ``neuron_dropout = p``: each hidden and output neuron is dead (never fires: no input, no
  bias) with probability p, one fixed draw per device;
* ``timing_jitter = k``: each decision window is read out after ``steps + U{-k..k}`` steps
  (at least 1) instead of ``steps``: a readout that comes early or late.

Each comes from its own stream of ``fault_seed``, so one can be switched on without changing
what the others draw.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import ClassVar

import numpy as np
import pydantic

from qnm_hw.core import registry
from qnm_hw.core.registry import Availability
from qnm_hw.hardware import neuromorphic, quantum
from qnm_hw.hardware.neuromorphic.backend import NeuromorphicBackend, NeuromorphicOptions, Runner
from qnm_hw.hardware.neuromorphic.spec import NetworkSpec
from qnm_hw.hardware.quantum.backend import QuantumBackend, QuantumOptions
from qnm_hw.hardware.quantum.truth import HardwareTruth

Rate = pydantic.confloat(ge=0.0, le=1.0)


class _FaultOptions(pydantic.BaseModel):
    inner: str
    fail_rate: Rate = 0.0  # type: ignore[valid-type]
    hang_rate: Rate = 0.0  # type: ignore[valid-type]
    malformed_rate: Rate = 0.0  # type: ignore[valid-type]
    hang_s: pydantic.confloat(gt=0.0, le=600.0) = 2.0  # type: ignore[valid-type]
    fault_seed: int = 0


class FaultyQuantumOptions(QuantumOptions, _FaultOptions):
    """Options of :class:`FaultyQuantumBackend`: the inner profile, the fault rates, outages.

    Attributes:
        outage_calls: Consecutive calls refused in each ``outage_period`` (0: no outage).
        outage_period: Calls per outage cycle; the outage takes its first ``outage_calls``.
    """

    outage_calls: int = pydantic.Field(0, ge=0, le=1_000_000)
    outage_period: int = pydantic.Field(10, ge=1, le=1_000_000)


class FaultyNeuroOptions(NeuromorphicOptions, _FaultOptions):
    """Options of :class:`FaultyNeuromorphicBackend`: the inner profile, fault rates, defects.

    Attributes:
        weight_noise: Relative SD of the fixed multiplicative weight mismatch.
        neuron_dropout: Probability that a hidden or output neuron is dead.
        timing_jitter: Largest early or late readout of a decision window, in steps.
    """

    weight_noise: float = pydantic.Field(0.0, ge=0.0, le=10.0)
    neuron_dropout: Rate = 0.0  # type: ignore[valid-type]
    timing_jitter: int = pydantic.Field(0, ge=0, le=10_000)


class _Faults:
    def __init__(self, opts: _FaultOptions) -> None:
        self.opts = opts
        self.rng = np.random.default_rng(opts.fault_seed)
        self.injected = {"fail": 0, "hang": 0, "malformed": 0}

    def draw(self) -> str:
        u = self.rng.random()
        o = self.opts
        for kind, rate in (
            ("fail", o.fail_rate),
            ("hang", o.hang_rate),
            ("malformed", o.malformed_rate),
        ):
            if u < rate:
                self.injected[kind] += 1
                return kind
            u -= rate
        return ""


class FaultyQuantumBackend(QuantumBackend):
    """A real quantum backend behind injected failures, hangs and malformed results."""

    Options: ClassVar[type[QuantumOptions]] = FaultyQuantumOptions

    def __init__(self, profile, options) -> None:  # noqa: D107
        super().__init__(profile, options)
        self.inner = quantum.load_backend(options.inner)
        self.exact = self.inner.exact
        self.faults = _Faults(options)
        self.calls = 0
        self.refused = 0

    @classmethod
    def availability(cls, options: FaultyQuantumOptions) -> Availability:
        """Available when the inner backend is."""
        return registry.availability(registry.load_profile(options.inner))

    def _device_truth(self) -> HardwareTruth:
        """The inner backend's truth (with its own record, if its profile names one)."""
        return self.inner.truth

    def _inject(self, result: list[np.ndarray]) -> list[np.ndarray]:
        kind = self.faults.draw()
        if kind == "fail":
            raise RuntimeError("injected fault: the quantum job failed")
        if kind == "hang":
            time.sleep(self.options.hang_s)
        if kind == "malformed":
            return [np.full_like(r, np.nan, dtype=np.float64) for r in result]
        return result

    def _outage(self) -> None:
        """Refuse the call if it falls in an outage (counted before anything runs)."""
        o, call = self.options, self.calls
        self.calls += 1
        if call % o.outage_period < o.outage_calls:
            self.refused += 1
            raise RuntimeError(f"injected outage: the quantum backend is down (call {call})")

    def _run_counts(self, items: Sequence, shots: Sequence[int]) -> list[np.ndarray]:
        self._outage()
        return self._inject(self.inner._run_counts(items, shots))

    def _run_probabilities(self, items: Sequence) -> list[np.ndarray]:
        self._outage()
        return self._inject(self.inner._run_probabilities(items))

    def rng_state(self) -> dict:
        """The inner backend's seed stream and the fault stream."""
        return {"inner": self.inner.rng_state(), "faults": self.faults.rng.bit_generator.state}

    def set_rng_state(self, state: dict) -> None:
        """Restore :meth:`rng_state` output, or the inner backend's own state alone.

        The inner's alone is what a checkpoint written without faults holds (faults injected
        into a trained policy): the inner stream continues from it, the fault stream from its
        start.
        """
        if set(state) != {"inner", "faults"}:
            self.inner.set_rng_state(state)
            return
        self.inner.set_rng_state(state["inner"])
        self.faults.rng.bit_generator.state = state["faults"]

    def close(self) -> None:
        """Close the inner backend."""
        self.inner.close()


class _Defects:
    """A device's fixed defects (weight mismatch, dead neurons) and its timing jitter.

    The mismatch and the dead neurons are drawn once, on the first network, from streams of
    ``fault_seed`` (so every network the device runs later has the same defects); the jitter
    is drawn per decision from a third stream.
    """

    def __init__(self, opts: FaultyNeuroOptions) -> None:
        self.opts = opts
        self._drawn: dict[str, np.ndarray] | None = None
        self.jitter_rng = np.random.default_rng([opts.fault_seed, 3])

    @property
    def changes_network(self) -> bool:
        """Whether the defects change the network a runner is built from."""
        return self.opts.weight_noise > 0 or self.opts.neuron_dropout > 0

    def _draw(self, spec: NetworkSpec) -> dict[str, np.ndarray]:
        if self._drawn is None:
            o = self.opts
            noise = np.random.default_rng([o.fault_seed, 1])
            dead = np.random.default_rng([o.fault_seed, 2])
            self._drawn = {
                "w_hidden": 1.0 + o.weight_noise * noise.standard_normal(spec.w_hidden.shape),
                "w_out": 1.0 + o.weight_noise * noise.standard_normal(spec.w_out.shape),
                "dead_hidden": dead.random(spec.n_hidden) < o.neuron_dropout,
                "dead_out": dead.random(spec.n_out) < o.neuron_dropout,
            }
        return self._drawn

    def apply(self, spec: NetworkSpec) -> NetworkSpec:
        """``spec`` as this device executes it: mismatched weights, dead neurons silent.

        A dead neuron gets no input: its incoming weights, synaptic constant and bias are 0,
        so its current never leaves 0 (the guard's inhibition only lowers it) and it never
        fires.
        """
        if not self.changes_network:
            return spec
        d = self._draw(spec)
        f32 = np.float32
        live_h, live_o = (~d["dead_hidden"]).astype(f32), (~d["dead_out"]).astype(f32)

        def const(c: np.ndarray | None, live: np.ndarray) -> np.ndarray | None:
            return None if c is None else (c * live).astype(f32)

        return spec.replace(
            w_hidden=(spec.w_hidden * d["w_hidden"] * live_h[:, None]).astype(f32),
            w_out=(spec.w_out * d["w_out"] * live_o[:, None]).astype(f32),
            b_hidden=(spec.b_hidden * live_h).astype(f32),
            b_out=(spec.b_out * live_o).astype(f32),
            c_hidden=const(spec.c_hidden, live_h),
            c_out=const(spec.c_out, live_o),
        )

    def window(self, steps: int) -> int:
        """The steps of the next decision window (``steps`` without jitter)."""
        k = self.opts.timing_jitter
        if k == 0:
            return steps
        return max(1, steps + int(self.jitter_rng.integers(-k, k + 1)))


class _FaultyRunner(Runner):
    """The inner runner behind injected faults and the device's defects.

    ``spec`` is the network as given (what a learner syncs); the inner runners execute it with
    the defects applied. A jittered window runs on an inner runner built for that many steps
    (built on first use, then kept and synced like the main one).
    """

    def __init__(
        self,
        build: Callable[[NetworkSpec], Runner],
        spec: NetworkSpec,
        n_agents: int,
        faults: _Faults,
        defects: _Defects,
        hang_s: float,
    ) -> None:
        self._build, self.defects = build, defects
        self.inner = build(defects.apply(spec))
        super().__init__(self.inner.spec, n_agents, f"faulty({self.inner.backend})")
        self.spec = spec.replace().validate() if defects.changes_network else self.inner.spec
        self.faults, self.hang_s = faults, hang_s
        self.cheap_weight_sync = self.inner.cheap_weight_sync
        self._windows: dict[int, Runner] = {self.inner.spec.steps: self.inner}

    def _runner_for(self, steps: int) -> Runner:
        if steps not in self._windows:
            self._windows[steps] = self._build(self.defects.apply(self.spec.replace(steps=steps)))
        return self._windows[steps]

    def decide(self, inputs: np.ndarray, *, raster: bool = False):  # noqa: D102
        kind = self.faults.draw()
        if kind == "fail":
            raise RuntimeError("injected fault: the neuromorphic runner failed")
        if kind == "hang":
            time.sleep(self.hang_s)
        runner = self._runner_for(self.defects.window(self.inner.spec.steps))
        return runner.decide(inputs, raster=raster)

    def _run(self, x: np.ndarray, raster: bool):  # pragma: no cover - decide is overridden
        return self.inner._run(x, raster)

    def update_weights(self, spec) -> None:  # noqa: D102
        self.spec = self._check_same_shape(spec)
        for steps, runner in self._windows.items():
            runner.update_weights(self.defects.apply(self.spec.replace(steps=steps)))

    def close(self) -> None:  # noqa: D102
        for runner in self._windows.values():
            runner.close()


class FaultyNeuromorphicBackend(NeuromorphicBackend):
    """A real neuromorphic backend whose runners fail or hang on cue."""

    Options: ClassVar[type[NeuromorphicOptions]] = FaultyNeuroOptions

    def __init__(self, profile, options) -> None:  # noqa: D107
        super().__init__(profile, options)
        # Built once, with its record applied once (not per runner built).
        self.inner = neuromorphic.load_backend(options.inner)

    @classmethod
    def availability(cls, options: FaultyNeuroOptions) -> Availability:
        """Available when the inner backend is."""
        return registry.availability(registry.load_profile(options.inner))

    @property
    def calibration(self):  # noqa: ANN201
        """The inner backend's record."""
        return self.inner.calibration

    def build(self, spec, n_agents: int) -> Runner:
        """Build the inner backend's runner (the device's defects applied) and wrap it."""
        o = self.options
        return _FaultyRunner(
            lambda s: self.inner.build(s, n_agents),
            spec,
            n_agents,
            _Faults(o),
            _Defects(o),
            o.hang_s,
        )

    def dynamics(self):  # noqa: D102 - the inner backend's: a learner trains through it
        return self.inner.dynamics()
