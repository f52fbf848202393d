"""The ``timing`` job: latency per decision and modelled energy per decision, any profile.

Wall-clock latency per decision (all agents in one call) of the profile as configured, with the
record's scale factors where the backend takes records (the calibrated mapping a run executes),
and the *modelled* energy per decision and agent (:mod:`~qnm_hw.hardware.neuromorphic.energy`:
Loihi operation counts and the dense-CPU baseline; a model, not a measurement).
"""

from __future__ import annotations

import time
from typing import ClassVar

import numpy as np

from qnm_hw.calibration.base import CalibrationJob, JobContext, JobResult, Results
from qnm_hw.calibration.networks import network_summary
from qnm_hw.calibration.quantization import Count, NetworkSettings, ObservationSettings
from qnm_hw.core.config import Section
from qnm_hw.hardware.neuromorphic.backend import NeuromorphicBackend
from qnm_hw.hardware.neuromorphic.energy import energy_per_decision
from qnm_hw.hardware.record_schema import NeuroRecord


class TimingSettings(Section):
    """``timing``: decisions timed, agents per decision."""

    n_agents: Count = 4
    decisions: Count = 50
    network: NetworkSettings = NetworkSettings()
    observations: ObservationSettings = ObservationSettings()


class TimingResults(Results):
    """Build time, latency (median, p90, per agent), modelled energy, the network timed."""

    build_s: float
    latency_ms_median: float
    latency_ms_p90: float
    latency_ms_per_agent: float
    energy_j_per_decision_loihi_model: float
    energy_j_per_decision_cpu_dense_model: float
    network: dict
    energy_note: str


def _calibrated(backend: NeuromorphicBackend, record: NeuroRecord) -> NeuromorphicBackend:
    """The backend with the record's scale factors (timing measures the calibrated mapping)."""
    if not backend.takes_records or not record.scale_factors:
        return backend
    calibrated = type(backend)(backend.profile, backend.options)
    calibrated.apply_record(record)
    return calibrated


class TimingJob(CalibrationJob):
    """Latency per decision and modelled energy per decision for the profile."""

    name = "timing"
    kind = "neuromorphic"
    description = "latency per decision (all agents in one call) and modelled energy"
    order = 20  # times the mapping the quantization job fitted
    Settings: ClassVar[type[Section]] = TimingSettings

    def run(
        self,
        backend: NeuromorphicBackend,
        settings: TimingSettings,
        record: NeuroRecord,
        context: JobContext,
    ) -> JobResult:
        """Time ``decisions`` decisions of ``n_agents`` agents after one warm-up."""
        given = settings.model_dump(exclude_unset=True)
        spec, inputs = context.network_and_inputs(given)
        n_agents, decisions = settings.n_agents, settings.decisions
        t0 = time.perf_counter()
        runner = _calibrated(backend, record).build(spec, n_agents)
        build_s = time.perf_counter() - t0
        lat, e_chip, e_cpu = [], [], []
        try:
            runner.decide(np.zeros((n_agents, spec.n_in), dtype=np.float32))  # warm-up
            for i in range(decisions):
                start = (i * n_agents) % max(len(inputs) - n_agents + 1, 1)
                dec = runner.decide(inputs[start : start + n_agents])
                lat.append(dec.latency_ms)
                e_chip.append(float(energy_per_decision(dec, runner.spec, "loihi-14nm").mean()))
                e_cpu.append(float(energy_per_decision(dec, runner.spec, "dense-45nm").mean()))
        finally:
            runner.close()
        lat_a = np.asarray(lat)
        results = TimingResults(
            build_s=build_s,
            latency_ms_median=float(np.median(lat_a)),
            latency_ms_p90=float(np.percentile(lat_a, 90)),
            latency_ms_per_agent=float(np.median(lat_a) / n_agents),
            energy_j_per_decision_loihi_model=float(np.mean(e_chip)),
            energy_j_per_decision_cpu_dense_model=float(np.mean(e_cpu)),
            network=network_summary(spec),
            energy_note="modelled from operation counts (qnm_hw.hardware.neuromorphic.energy), "
            "not measured",
        )
        ran = {**given, "n_agents": n_agents, "decisions": decisions}
        return JobResult(ran, {"latency_ms": lat_a.tolist()}, results)

    def merge(self, record: NeuroRecord, result: JobResult) -> NeuroRecord:
        """Nothing of the mapping: the timing is a report (the job's entry)."""
        return record

    def summary(self, result: JobResult) -> str:
        """``L ms/decision; modelled E J/decision/agent (Loihi 14 nm)``."""
        res = result.results
        assert isinstance(res, TimingResults)
        return (
            f"{res.latency_ms_median:.2f} ms/decision; modelled "
            f"{res.energy_j_per_decision_loihi_model:.3g} J/decision/agent (Loihi 14 nm)"
        )
