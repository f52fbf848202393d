"""The mitigation strategy a calibration record recommends for a shot budget."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from qnm_hw.core.errors import ConfigError
from qnm_hw.hardware.records import read_record, validate_record


def _record_of(record_or_backend: Any) -> tuple[dict[str, Any], Any]:
    if isinstance(record_or_backend, dict):
        return validate_record(record_or_backend), None
    if isinstance(record_or_backend, str | Path):
        return read_record(record_or_backend), None
    rec = getattr(record_or_backend, "calibration_record", None)
    name = getattr(record_or_backend, "name", type(record_or_backend).__name__)
    if rec is None:
        raise ConfigError(
            f'mitigation = "auto" needs a calibration record, and backend {name!r} has none: '
            f'set `calibration = "<record>.json"` in its profile after running `qnm-hw '
            f"calibrate --quantum {name} --job mitigation`, or set mitigation explicitly"
        )
    return rec, record_or_backend


def recommend(record_or_backend: Any, shots: int) -> tuple[str, ...]:
    """The recommended mitigation (``()``, ``("readout",)``, ``("zne",)`` or both) for ``shots``.

    Args:
        record_or_backend: A record dict, a record path, or a quantum backend holding one
            (``backend.calibration_record``, set from its profile's ``calibration`` option);
            an ideal simulator (Aer with ``device = "none"``) needs none and gets ``()``.
        shots: The shot budget per circuit; the record's nearest budget (in log scale) answers.

    Raises:
        ConfigError: no record, or the record has no mitigation job, or (for a backend) the
            record's ZNE settings differ from the backend's.
    """
    if isinstance(shots, bool) or not isinstance(shots, int) or shots < 1:
        raise ConfigError(f"shots must be a positive integer, got {shots!r}")
    if not isinstance(record_or_backend, dict | str | Path) and (
        getattr(record_or_backend, "device", object()) is None
    ):
        return ()  # an ideal simulator: no noise, nothing to mitigate
    rec, backend = _record_of(record_or_backend)
    job = rec.get("jobs", {}).get("mitigation")
    if job is None:
        raise ConfigError(
            f"calibration record of {rec['backend']!r} has no mitigation job; run `qnm-hw "
            f"calibrate --quantum {rec['backend']} --job mitigation`"
        )
    if backend is not None:
        s, o = job["settings"], backend.options
        mine = (list(o.zne_scale_factors), int(o.zne_order), o.zne_fold)
        theirs = (s.get("zne_scale_factors"), s.get("zne_order"), s.get("zne_fold"))
        if [float(x) for x in mine[0]] != [float(x) for x in theirs[0] or []] or mine[1:] != tuple(
            theirs[1:]
        ):
            raise ConfigError(
                f"the mitigation calibration of {rec['backend']!r} used ZNE settings {theirs} "
                f"but the backend uses {mine}; re-run `qnm-hw calibrate --quantum "
                f"{rec['backend']} --job mitigation`"
            )
    budgets = job["results"]["budgets"]
    best = min(budgets, key=lambda b: abs(math.log(b["shots"]) - math.log(shots)))
    return tuple(best["recommended"])
