"""The mitigation stack a calibration record recommends for a shot budget (``auto``).

The record's ``mitigation`` job measured the RMSE of every strategy at each shot budget; the
budget nearest the caller's (in log scale) answers, with the lowest-RMSE strategy whose
techniques can run here (M3 needs the optional mthree). A record with measured readout
confusions but no mitigation job (``--job readout`` only, e.g. on a real device, where the
mitigation job's repetitions cost real shots) recommends readout mitigation: on every budget
the shipped aer-noisy job measured, readout beats raw (README, "Calibration jobs").
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path
from typing import Any

from qnm_hw.core.errors import ConfigError, ValidationError
from qnm_hw.hardware.mitigation import TECHNIQUES, ZNE, Readout, Stack, Technique
from qnm_hw.hardware.quantum import QuantumBackend
from qnm_hw.hardware.record_schema import QuantumRecord
from qnm_hw.hardware.records import read_record


def _record_of(source: QuantumRecord | str | Path | QuantumBackend) -> QuantumRecord:
    if isinstance(source, QuantumRecord):
        return source
    if isinstance(source, str | Path):
        rec = read_record(source)
        if not isinstance(rec, QuantumRecord):
            raise ConfigError(f"{source} is a {rec.kind} record; auto needs a quantum one")
        return rec
    rec = source.record
    if rec is None:
        raise ConfigError(
            f'mitigation = "auto" needs a calibration record, and backend {source.name!r} has '
            f"none: run `qnm-hw calibrate --quantum {source.name} --job readout --out R.json` "
            "(and --job mitigation) and pass --calibration R.json, or set mitigation explicitly"
        )
    return rec


def _runnable(name: str) -> bool:
    return "m3" not in name.split("+") or importlib.util.find_spec("mthree") is not None


def _stack(names: list[str], zne_settings: dict[str, Any], backend: str) -> Stack:
    try:
        parts: list[Technique] = [
            ZNE.from_settings(zne_settings) if n == "zne" else TECHNIQUES[n]() for n in names
        ]
    except (ValidationError, TypeError) as err:
        raise ConfigError(
            f"the mitigation job of {backend!r} records ZNE settings this build cannot use "
            f"({err}); re-run `qnm-hw calibrate --quantum {backend} --job mitigation`"
        ) from None
    return Stack(*parts)


def recommend(source: QuantumRecord | str | Path | QuantumBackend, shots: int) -> Stack:
    """The recommended mitigation stack for ``shots`` (module docstring).

    Args:
        source: A record, a record path, or a quantum backend (its applied record:
            :func:`qnm_hw.hardware.records.choose_record`); an ideal simulator needs none and
            gets the empty stack.
        shots: The shot budget of one estimate.

    Raises:
        ConfigError: no record, or a record with neither a mitigation job nor measured
            readout confusions.
    """
    if isinstance(shots, bool) or not isinstance(shots, int) or shots < 1:
        raise ConfigError(f"shots must be a positive integer, got {shots!r}")
    if isinstance(source, QuantumBackend) and source.truth.ideal:
        return Stack()  # an ideal simulator: no noise, nothing to mitigate
    rec = _record_of(source)
    job = rec.mitigation
    if job is None:
        if rec.measured_readout_qubits():
            return Stack(Readout())
        raise ConfigError(
            f"calibration record of {rec.backend!r} has neither a mitigation job nor "
            f"measured readout; run `qnm-hw calibrate --quantum {rec.backend} --job "
            "mitigation` (or --job readout)"
        )
    budgets = job.results.budgets
    best = min(budgets, key=lambda b: abs(math.log(b.shots) - math.log(shots)))
    strategies = {k: v for k, v in best.strategies.items() if _runnable(k)}
    name = min(strategies, key=lambda k: (strategies[k].rmse, k.count("+"), k != "raw"))
    names = [] if name == "raw" else name.split("+")
    return _stack(names, job.zne_settings(), rec.backend)
