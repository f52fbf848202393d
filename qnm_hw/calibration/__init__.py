"""Calibration jobs over the hardware base APIs.

* :func:`run_calibration` — run ``readout`` / ``gates`` / ``mitigation`` (quantum) or
  ``quantization`` / ``timing`` (neuromorphic) on a backend profile; write its record.
* :func:`recommend` — the mitigation strategy a record recommends for a shot budget.

The record format itself (validated on every load, refused when stale) is what the hardware
reads, so it lives below this layer, in :mod:`qnm_hw.hardware.records`; the calibrated Target
is :func:`qnm_hw.hardware.quantum.truth.calibrated_target`.
"""

from qnm_hw.calibration.jobs import run_calibration
from qnm_hw.calibration.recommend import recommend

__all__ = ["recommend", "run_calibration"]
