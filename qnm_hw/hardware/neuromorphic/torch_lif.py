"""``torch-lif``: the batched torch LIF, the training substrate (same step code as the learner)."""

from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
import pydantic
import torch

from qnm_hw.hardware.neuromorphic.backend import NeuromorphicBackend, NeuromorphicOptions, Runner
from qnm_hw.hardware.neuromorphic.dynamics import run_window, window_params
from qnm_hw.hardware.neuromorphic.spec import NetworkSpec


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
    """All agents as one batch of the torch window."""

    def __init__(self, spec: NetworkSpec, n_agents: int, backend: str, opts: TorchLIFOptions):
        super().__init__(spec, n_agents, backend)
        self._dtype = getattr(torch, opts.dtype)
        self._threads = opts.threads
        self._params = window_params(spec, self._dtype)

    def update_weights(self, spec: NetworkSpec) -> None:
        """Swap the parameter tensors (no rebuild exists to avoid: microseconds)."""
        super().update_weights(spec)
        self._params = window_params(self.spec, self._dtype)

    def _run(self, x: np.ndarray, raster: bool):
        s = self.spec
        old = torch.get_num_threads()
        torch.set_num_threads(self._threads)
        try:
            with torch.no_grad():
                r = run_window(
                    self._params,
                    torch.from_numpy(x).to(self._dtype),
                    steps=s.steps,
                    dt=s.dt,
                    tau_rc=s.tau_rc,
                    tau_ref=s.tau_ref,
                    tau_syn=s.tau_syn,
                    min_voltage=s.min_voltage,
                    record=raster,
                )
        finally:
            torch.set_num_threads(old)
        guard = r.guard_counts.sum(1).numpy() if r.guard_counts is not None else np.zeros(len(x))
        hr = r.hidden_raster.numpy().astype(np.uint8) if raster else None
        return r.out_counts.numpy(), r.hidden_counts.sum(1).numpy(), guard, hr


class TorchLIFBackend(NeuromorphicBackend):
    """Batched LIF in torch on the CPU."""

    Options: ClassVar[type[NeuromorphicOptions]] = TorchLIFOptions

    def build(self, spec: NetworkSpec, n_agents: int) -> Runner:
        """Build the runner (a parameter copy; nothing to compile)."""
        return TorchLIFRunner(self.prepare(spec, n_agents), n_agents, self.name, self.options)
