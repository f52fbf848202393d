"""Torch executors: ``torch-lif`` (Nengo's LIF), ``twin`` (another profile's twin), ``nir-cubalif``.

One runner, :class:`TorchLIFRunner`, executes a backend's declared
:class:`~qnm_hw.hardware.neuromorphic.dynamics.Dynamics` for all agents as one batch — the same
code the learner trains through — :data:`DECIDE_CHUNK_ROWS` agents per window call (a fleet
no larger is one call):

* ``torch-lif``: Nengo's LIF, step for step (the training substrate of nengo-cpu);
* ``twin`` (profile ``loihi-twin``): the differentiable twin of another profile (option ``of``),
  e.g. the Loihi emulator's bit-exact twin; a port's reference executes the twin of the profile
  a policy was trained on, so the reference is the network as trained;
* ``nir-cubalif``: NIR's own CubaLIF dynamics
  (:class:`~qnm_hw.hardware.neuromorphic.dynamics.NIRCubaLIF`), the network flavour any NIR
  reader reproduces from the graph alone;
* ``nir-portable`` (``torch-nir-portable``): NIR's CubaLIF as Rockpool, Sinabs, Norse and snnTorch
  integrate it (:class:`~qnm_hw.hardware.neuromorphic.dynamics.NIRPortable`), the flavour their
  own NIR imports reproduce (``qnm-hw export --flavour``).
"""

from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
import pydantic
import torch

from qnm_hw.core.registry import Availability, Profile, availability, load_profile
from qnm_hw.hardware.neuromorphic import load_backend
from qnm_hw.hardware.neuromorphic.backend import NeuromorphicBackend, NeuromorphicOptions, Runner
from qnm_hw.hardware.neuromorphic.dynamics import (
    Dynamics,
    NIRCubaLIF,
    NIRPortable,
    NIRPortableZero,
    window_params,
)
from qnm_hw.hardware.neuromorphic.spec import NetworkSpec
from qnm_hw.hardware.records import RecordSource

#: Agents per window call of a decision: a window's working set is ``[steps, agents, neurons]``
#: float64 tensors, 20 MB each for 1,000 agents (one call on them took 1.5x the time of
#: 128-agent calls on the Loihi twin, most of it page faults: docs/fleets.md).
DECIDE_CHUNK_ROWS = 128


class TorchLIFOptions(NeuromorphicOptions):
    """Options of ``torch-lif``.

    Attributes:
        dtype: ``float64`` reproduces Nengo's spike trains exactly; ``float32`` is what the
            learner trains in (counts agree to > 99%).
        threads: torch intra-op threads while deciding (small batches: 1 is fastest, and
            leaves the other cores to numpy/BLAS instead of fighting them).
    """

    dtype: Literal["float64", "float32"] = "float64"
    threads: int = pydantic.Field(default=1, ge=1, le=256)


class TorchLIFRunner(Runner):
    """All agents as one batch of a torch window (the backend's declared dynamics)."""

    def __init__(
        self,
        spec: NetworkSpec,
        n_agents: int,
        backend: str,
        opts: TorchLIFOptions,
        dynamics: Dynamics,
    ):
        super().__init__(spec, n_agents, backend)
        self.dynamics = dynamics
        self._dtype = getattr(torch, opts.dtype)
        self._threads = opts.threads
        self._params = window_params(spec, self._dtype)

    def update_weights(self, spec: NetworkSpec) -> None:
        """Swap the parameter tensors (no rebuild exists to avoid: microseconds)."""
        super().update_weights(spec)
        self._params = window_params(self.spec, self._dtype)

    def _run(self, x: np.ndarray, raster: bool):
        old = torch.get_num_threads()
        torch.set_num_threads(self._threads)
        try:
            with torch.inference_mode():  # the same values as no_grad, 1.09x (docs/performance.md)
                parts = [
                    self._window(x[i : i + DECIDE_CHUNK_ROWS], raster)
                    for i in range(0, max(len(x), 1), DECIDE_CHUNK_ROWS)
                ]
        finally:
            torch.set_num_threads(old)
        counts, hidden, guard, hr = (np.concatenate(column) for column in zip(*parts, strict=True))
        return counts, hidden, guard, (hr if raster else None)

    def _window(self, x: np.ndarray, raster: bool) -> tuple[np.ndarray, ...]:
        """One window call on some agents' rows: out counts, hidden and guard spikes, raster."""
        r = self.dynamics.window(
            self._params, torch.from_numpy(x).to(self._dtype), self.spec, record=raster
        )
        guard = r.guard_counts.sum(1).numpy() if r.guard_counts is not None else np.zeros(len(x))
        hr = r.hidden_raster.numpy().astype(np.uint8) if raster else np.zeros(0, np.uint8)
        return r.out_counts.numpy(), r.hidden_counts.sum(1).numpy(), guard, hr


class TorchLIFBackend(NeuromorphicBackend):
    """Batched LIF in torch on the CPU."""

    Options: ClassVar[type[NeuromorphicOptions]] = TorchLIFOptions

    def build(self, spec: NetworkSpec, n_agents: int) -> Runner:
        """Build the runner (a parameter copy; nothing to compile)."""
        spec = self.prepare(spec, n_agents)
        return TorchLIFRunner(spec, n_agents, self.name, self.options, self.dynamics())


class TwinOptions(TorchLIFOptions):
    """Options of ``twin``.

    Attributes:
        of: The neuromorphic profile (name or TOML path) whose differentiable twin this runs.
    """

    of: str


class TwinBackend(TorchLIFBackend):
    """Another profile's twin (its :meth:`~NeuromorphicBackend.dynamics`), executed in torch."""

    Options: ClassVar[type[NeuromorphicOptions]] = TwinOptions

    @classmethod
    def availability(cls, options: TwinOptions) -> Availability:
        """The twin needs what its profile needs (nengo-loihi for the Loihi twin)."""
        return availability(load_profile(options.of))

    def __init__(self, profile: Profile, options: TwinOptions) -> None:
        super().__init__(profile, options)
        # The ``of`` backend, built once with its record applied (as a run of it would be).
        self.of = load_backend(options.of)

    @property
    def calibration(self) -> RecordSource | None:
        """The record the ``of`` backend applied (its twin maps with it)."""
        return self.of.calibration

    def dynamics(self) -> Dynamics:
        """The dynamics the ``of`` profile declares."""
        return self.of.dynamics()


class NIRBackend(TorchLIFBackend):
    """NIR's CubaLIF dynamics in torch: the flavour a reader of the NIR graph alone reproduces."""

    def dynamics(self) -> Dynamics:
        """:class:`~qnm_hw.hardware.neuromorphic.dynamics.NIRCubaLIF`."""
        return NIRCubaLIF()


class NIRPortableOptions(TorchLIFOptions):
    """Options of ``torch-nir-portable``.

    Attributes:
        reset: ``subtract`` (Rockpool, Sinabs: ``floor(v)`` spikes, ``v -= n``) or ``zero``
            (NIR's ``v_reset``, as Norse and snnTorch reset).
    """

    reset: Literal["subtract", "zero"] = "subtract"


class NIRPortableBackend(TorchLIFBackend):
    """NIR's CubaLIF as the NIR readers integrate it (current first, bias through the synapse)."""

    Options: ClassVar[type[NeuromorphicOptions]] = NIRPortableOptions

    def dynamics(self) -> Dynamics:
        """:class:`~qnm_hw.hardware.neuromorphic.dynamics.NIRPortable` with the profile's reset."""
        return NIRPortableZero() if self.options.reset == "zero" else NIRPortable()
