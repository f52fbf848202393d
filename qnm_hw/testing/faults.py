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
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import ClassVar

import numpy as np
import pydantic

from qnm_hw.core import registry
from qnm_hw.core.registry import Availability
from qnm_hw.hardware import neuromorphic, quantum
from qnm_hw.hardware.neuromorphic.backend import NeuromorphicBackend, NeuromorphicOptions, Runner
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
    """Options of :class:`FaultyQuantumBackend`: the inner profile and the fault rates."""


class FaultyNeuroOptions(NeuromorphicOptions, _FaultOptions):
    """Options of :class:`FaultyNeuromorphicBackend`: the inner profile and the fault rates."""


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

    def _run_counts(self, items: Sequence, shots: Sequence[int]) -> list[np.ndarray]:
        return self._inject(self.inner._run_counts(items, shots))

    def _run_probabilities(self, items: Sequence) -> list[np.ndarray]:
        return self._inject(self.inner._run_probabilities(items))

    def rng_state(self) -> dict:
        """The inner backend's seed stream and the fault stream."""
        return {"inner": self.inner.rng_state(), "faults": self.faults.rng.bit_generator.state}

    def set_rng_state(self, state: dict) -> None:
        """Restore :meth:`rng_state` output."""
        self.inner.set_rng_state(state["inner"])
        self.faults.rng.bit_generator.state = state["faults"]

    def close(self) -> None:
        """Close the inner backend."""
        self.inner.close()


class _FaultyRunner(Runner):
    def __init__(self, inner: Runner, faults: _Faults, hang_s: float) -> None:
        super().__init__(inner.spec, inner.n_agents, f"faulty({inner.backend})")
        self.inner, self.faults, self.hang_s = inner, faults, hang_s
        self.cheap_weight_sync = inner.cheap_weight_sync

    def decide(self, inputs: np.ndarray, *, raster: bool = False):  # noqa: D102
        kind = self.faults.draw()
        if kind == "fail":
            raise RuntimeError("injected fault: the neuromorphic runner failed")
        if kind == "hang":
            time.sleep(self.hang_s)
        return self.inner.decide(inputs, raster=raster)

    def _run(self, x: np.ndarray, raster: bool):  # pragma: no cover - decide is overridden
        return self.inner._run(x, raster)

    def update_weights(self, spec) -> None:  # noqa: D102
        self.inner.update_weights(spec)
        self.spec = self.inner.spec

    def close(self) -> None:  # noqa: D102
        self.inner.close()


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
        """Build the inner backend's runner and wrap it."""
        inner = self.inner.build(spec, n_agents)
        return _FaultyRunner(inner, _Faults(self.options), self.options.hang_s)
