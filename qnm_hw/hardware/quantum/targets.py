"""A Qiskit ``Target`` carrying a record's measured errors, for noise-adaptive transpilation.

The device's own Target is copied and each instruction the record measured gets the measured
error (durations stay the device's): single-qubit gates from per-qubit lists, two-qubit gates
from ``"a-b"`` edge tables (both directions), ``measure`` from the mean misassignment of the
readout confusion matrix. ``generate_preset_pass_manager(target=...)``'s VF2Layout and
VF2PostLayout then score layouts by what was measured, not by what the device reported.
"""

from __future__ import annotations

import copy
from typing import Any

from qiskit.transpiler import InstructionProperties, Target

from qnm_hw.core.errors import ConfigError


def _set(target: Target, name: str, qargs: tuple[int, ...], error: float) -> None:
    props = target[name].get(qargs)
    duration = props.duration if props is not None else None
    target.update_instruction_properties(
        name, qargs, InstructionProperties(duration=duration, error=float(error))
    )


def calibrated_target(base: Target, record: dict[str, Any]) -> Target:
    """A copy of ``base`` with the record's gate and readout errors.

    Raises:
        ConfigError: the record describes a device of another size.
    """
    n = int(record["num_qubits"])
    if base.num_qubits != n:
        raise ConfigError(
            f"calibration record describes {n} qubits but the device has {base.num_qubits}; "
            "it belongs to another device: re-run `qnm-hw calibrate`"
        )
    target = copy.deepcopy(base)
    names = set(target.operation_names)
    for name, table in record.get("gate_errors", {}).items():
        if name not in names:
            continue
        if isinstance(table, list):
            for q, e in enumerate(table):
                if (q,) in target[name]:
                    _set(target, name, (q,), e)
        else:
            for key, e in table.items():
                a, b = (int(x) for x in key.split("-"))
                for qargs in ((a, b), (b, a)):
                    if qargs in target[name]:
                        _set(target, name, qargs, e)
    if "measure" in names and record.get("sources", {}).get("readout_confusion") == "measured":
        for q, m in enumerate(record["readout_confusion"]):
            if (q,) in target["measure"]:
                _set(target, "measure", (q,), 0.5 * (m[1][0] + m[0][1]))
    return target


def two_qubit_gate(target: Target) -> str | None:
    """The name of the Target's (first) two-qubit basis gate, e.g. ``cx`` or ``ecr``."""
    for name in sorted(target.operation_names):
        op = target.operation_from_name(name)
        if getattr(op, "num_qubits", 0) == 2 and name not in ("swap",):
            return name
    return None
