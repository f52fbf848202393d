"""Calibration jobs and records.

* :func:`run_calibration` — run ``readout`` / ``gates`` / ``mitigation`` (quantum) or
  ``quantization`` / ``timing`` (neuromorphic) on a backend profile; write its record.
* :func:`load_record`, :func:`read_record`, :func:`validate_record` — records are validated on
  every load and refused when stale (:mod:`.records`).
* :func:`calibrated_target` — the device Target with measured errors (noise-adaptive layout).
* :func:`recommend` — the mitigation strategy a record recommends for a shot budget.
"""

from qnm_hw.calibration.jobs import run_calibration
from qnm_hw.calibration.recommend import recommend
from qnm_hw.calibration.records import (
    fingerprint,
    load_record,
    read_record,
    staleness,
    validate_record,
    write_record,
)
from qnm_hw.hardware.quantum.targets import calibrated_target

__all__ = [
    "calibrated_target",
    "fingerprint",
    "load_record",
    "read_record",
    "recommend",
    "run_calibration",
    "staleness",
    "validate_record",
    "write_record",
]
