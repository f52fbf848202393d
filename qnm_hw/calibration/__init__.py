"""Calibration jobs over the hardware base APIs.

* :func:`run_calibration` — run jobs (``readout`` / ``gates`` / ``mitigation`` on quantum
  backends, ``quantization`` / ``timing`` on neuromorphic ones, and any a package registers)
  on a backend profile; write its record.
* :class:`~qnm_hw.calibration.base.CalibrationJob` — the interface each job implements, one
  file per job; the registry (:mod:`~qnm_hw.calibration.registry`) finds them through the
  ``qnm_hw.calibration_jobs`` entry points.
* :func:`recommend` — the mitigation strategy a record recommends for a shot budget.

The record format itself (typed, validated once where it enters, refused when stale) is what
the hardware reads, so it lives below this layer, in :mod:`qnm_hw.hardware.record_schema` and
:mod:`qnm_hw.hardware.records`; the calibrated Target is
:func:`qnm_hw.hardware.quantum.truth.calibrated_target`.
"""

from qnm_hw.calibration.base import CalibrationJob, JobResult, JobTable
from qnm_hw.calibration.jobs import CalibrationRun, run_calibration
from qnm_hw.calibration.recommend import recommend
from qnm_hw.calibration.registry import register_job

__all__ = [
    "CalibrationJob",
    "CalibrationRun",
    "JobResult",
    "JobTable",
    "recommend",
    "register_job",
    "run_calibration",
]
