"""The ``quantization`` job (nengo-loihi profiles): the Loihi mapping's per-layer scale factors.

The Loihi mapping discretises each bias-driven layer against the largest current it may see
(``scale_factors`` x the per-neuron bound, see :mod:`qnm_hw.hardware.neuromorphic.loihi`): a
factor below 1 buys resolution and clips rare large currents, above 1 the reverse. A grid search
over per-layer factors (hidden x guard) picks the pair whose greedy actions agree most with the
reference simulator (nengo-cpu by default) on the recorded inputs; ties go to the factors
closest to 1 (the unscaled mapping). The record's ``scale_factors`` are what the emulator (and
its twin) map with once the record is applied.
"""

from __future__ import annotations

import itertools
from typing import Annotated, Any, ClassVar

import numpy as np
from pydantic import Field

from qnm_hw.calibration.base import CalibrationJob, JobContext, JobResult, Results
from qnm_hw.calibration.networks import greedy, network_summary
from qnm_hw.core.config import Section
from qnm_hw.core.registry import Backend
from qnm_hw.hardware.neuromorphic import load_backend
from qnm_hw.hardware.record_schema import NeuroRecord

Count = Annotated[int, Field(ge=1, le=10_000_000, strict=True)]
NonNegInt = Annotated[int, Field(ge=0, le=10_000_000, strict=True)]
Factor = Annotated[float, Field(gt=0.0, le=1e6)]


class NetworkSettings(Section):
    """Overrides of the network a neuromorphic job calibrates for when no policy is given.

    That network is the workload's (the command line: the untrained network of the run
    config given by ``--preset``/``--config``/``--seed``); a field left out keeps its value.
    """

    n_hidden: Count | None = None
    steps: Count | None = None
    seed: NonNegInt | None = None


class ObservationSettings(Section):
    """The recorded observations of a neuromorphic job (prior rollouts)."""

    size: Annotated[
        list[Annotated[int, Field(ge=4, le=512)]], Field(min_length=3, max_length=3)
    ] = [20, 20, 6]
    n_agents: Count = 4
    max_cycles: Count = 50
    episodes: Count = 1
    seed: NonNegInt = 0
    max_rows: Count = 400


class QuantizationSettings(Section):
    """``quantization``: the grid of per-layer scale factors and the reference simulator."""

    reference: str = "nengo-cpu"
    batch: Count = 50
    hidden_factors: Annotated[list[Factor], Field(min_length=1)] = [0.5, 0.75, 1.0, 1.5, 2.0]
    guard_factors: Annotated[list[Factor], Field(min_length=1)] = [0.5, 1.0, 2.0]
    network: NetworkSettings = NetworkSettings()
    observations: ObservationSettings = ObservationSettings()


class QuantizationResults(Results):
    """The best factors, their agreement (and the unscaled one's), the reference, the network."""

    scale_factors: dict[str, float]
    agreement: float
    agreement_unscaled: float | None
    reference: str
    network: dict[str, Any]


class QuantizationJob(CalibrationJob):
    """Grid search of per-layer scale factors for action agreement; module docstring."""

    name = "quantization"
    kind = "neuromorphic"
    description = "per-layer scale factors of the Loihi mapping that agree most with nengo-cpu"
    order = 10
    Settings: ClassVar[type[Section]] = QuantizationSettings

    def applies_to(self, backend: Backend) -> str | None:
        """nengo-loihi profiles only: it fits their mapping."""
        if backend.profile.implementation != "nengo-loihi":
            return (
                f"the quantization job applies to nengo-loihi profiles (loihi-emu, loihi), not "
                f"{backend.name!r} ({backend.profile.implementation})"
            )
        return None

    def run(
        self, backend: Any, settings: QuantizationSettings, record: Any, context: JobContext
    ) -> JobResult:
        """Every grid point's agreement with the reference; the best (module docstring)."""
        given = settings.model_dump(exclude_unset=True)
        spec, inputs = context.network_and_inputs(given)
        reference = load_backend(settings.reference)
        ref_runner = reference.build(spec, settings.batch)
        try:
            ref_actions, _ = greedy(ref_runner, inputs)
        finally:
            ref_runner.close()
        hidden = [float(f) for f in settings.hidden_factors]
        guard = [float(f) for f in settings.guard_factors] if spec.guard is not None else [1.0]
        grid = []
        for fh, fg in itertools.product(hidden, guard):
            opts = backend.options.model_copy(
                update={"scale_factors": {"hidden": fh, "guard": fg}, "calibration": None}
            )
            runner = type(backend)(backend.profile, opts).build(spec, settings.batch)
            try:
                acts, _ = greedy(runner, inputs)
            finally:
                runner.close()
            agreement = float(np.mean(acts == ref_actions))
            grid.append({"hidden": fh, "guard": fg, "agreement": agreement})
        best = max(
            grid,
            key=lambda g: (g["agreement"], -abs(np.log(g["hidden"])) - abs(np.log(g["guard"]))),
        )
        unscaled = next((g for g in grid if g["hidden"] == 1.0 and g["guard"] == 1.0), None)
        results = QuantizationResults(
            scale_factors={"hidden": best["hidden"], "guard": best["guard"]},
            agreement=best["agreement"],
            agreement_unscaled=None if unscaled is None else unscaled["agreement"],
            reference=reference.name,
            network=network_summary(spec),
        )
        return JobResult({**given, "rows": int(len(inputs))}, {"grid": grid}, results)

    def merge(self, record: NeuroRecord, result: JobResult) -> NeuroRecord:
        """The fitted factors become the record's ``scale_factors``."""
        res = result.results
        assert isinstance(res, QuantizationResults)
        return record.merged(scale_factors=res.scale_factors)

    def summary(self, result: JobResult) -> str:
        """``factors hidden h, guard g: agreement a``."""
        res = result.results
        assert isinstance(res, QuantizationResults)
        f = res.scale_factors
        return f"factors hidden {f['hidden']}, guard {f['guard']}: agreement {res.agreement:.3f}"
