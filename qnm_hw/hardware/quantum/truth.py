"""One object holding a quantum backend's hardware truth: :class:`HardwareTruth`.

Everything a compile, a mitigation or a calibration needs to know about the hardware lives in
one immutable object, owned by the :class:`~qnm_hw.hardware.quantum.backend.QuantumBackend` base:

* ``target``: a Qiskit ``Target`` with per-qubit and per-edge errors and durations (what the
  noise-adaptive layout scores and what circuits compile onto);
* ``confusions``: per physical qubit, the 2x2 readout confusion ``M[i, j] = P(read i | prep j)``
  (what readout mitigation inverts);
* ``provenance``: where each of those came from (``reported`` by the device, or ``measured`` by
  a calibration record, with the record's path and creation time);
* ``fingerprint``: SHA-256 of the device's *structure* (name, qubits, coupling, instruction
  names), not of its drifting error numbers, so a record measured yesterday still matches.

Every backend builds its device truth once (``QuantumBackend._device_truth``); applying a
calibration record (:meth:`HardwareTruth.with_record`) returns a new truth whose Target carries
the measured gate and readout errors and whose confusions are the measured ones, for exactly the
qubits the record measured; :meth:`HardwareTruth.record_fields` writes the device description a
record starts from. The measured reason for one object: before it, the same facts sat in four
places (``target``, ``device_target``, ``calibration_record``, ``Device.confusions``) reached by
``getattr``, so only Aer could be calibrated.
"""

from __future__ import annotations

import copy
import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from qiskit.transpiler import InstructionProperties, Target

from qnm_hw.core.errors import ConfigError
from qnm_hw.hardware.record_schema import QuantumDevice, QuantumRecord
from qnm_hw.hardware.records import RecordSource


def two_qubit_gate(target: Target) -> str | None:
    """The name of the Target's (first) two-qubit basis gate, e.g. ``cx`` or ``ecr``."""
    for name in sorted(target.operation_names):
        op = target.operation_from_name(name)
        if getattr(op, "num_qubits", 0) == 2 and name not in ("swap",):
            return name
    return None


def target_error(target: Target, name: str, qargs: tuple[int, ...]) -> float:
    """The Target's error of ``name`` on ``qargs`` (0 where it reports none)."""
    if name not in target.operation_names:
        return 0.0
    props = target[name].get(qargs)
    return float(props.error) if props is not None and props.error is not None else 0.0


def symmetric_confusions(target: Target) -> np.ndarray:
    """Per-qubit confusions from the Target's (symmetric) ``measure`` error: ``[n, 2, 2]``."""
    errs = [target_error(target, "measure", (q,)) for q in range(target.num_qubits)]
    return np.array([[[1 - e, e], [e, 1 - e]] for e in errs], dtype=np.float64)


def _set_error(target: Target, name: str, qargs: tuple[int, ...], error: float) -> None:
    props = target[name].get(qargs)
    duration = props.duration if props is not None else None
    target.update_instruction_properties(
        name, qargs, InstructionProperties(duration=duration, error=float(error))
    )


def calibrated_target(base: Target, record: QuantumDevice) -> Target:
    """A copy of ``base`` with a record's gate and (measured) readout errors.

    Durations stay the device's. Single-qubit gates come from per-qubit lists, two-qubit gates
    from ``"a-b"`` edge tables (both directions), ``measure`` from the mean misassignment of the
    measured confusion matrices (only of the qubits the record measured).

    Raises:
        ConfigError: the record describes a device of another size.
    """
    n = record.num_qubits
    if base.num_qubits != n:
        raise ConfigError(
            f"calibration record describes {n} qubits but the device has {base.num_qubits}; "
            "it belongs to another device: re-run `qnm-hw calibrate`"
        )
    target = copy.deepcopy(base)
    names = set(target.operation_names)
    for name, table in record.gate_errors.items():
        if name not in names:
            continue
        if isinstance(table, list):
            for q, e in enumerate(table):
                if (q,) in target[name]:
                    _set_error(target, name, (q,), e)
        else:
            for key, e in table.items():
                a, b = (int(x) for x in key.split("-"))
                for qargs in ((a, b), (b, a)):
                    if qargs in target[name]:
                        _set_error(target, name, qargs, e)
    if "measure" in names:
        for q in record.measured_readout_qubits():
            m = record.readout_confusion[q]
            if (q,) in target["measure"]:
                _set_error(target, "measure", (q,), 0.5 * (m[1][0] + m[0][1]))
    return target


@dataclass(frozen=True)
class HardwareTruth:
    """A quantum backend's hardware truth (see module docstring).

    Attributes:
        target: The Target circuits compile onto (errors per qubit and edge, durations).
        confusions: ``[num_qubits, 2, 2]`` readout confusions, ``M[q][i, j] = P(i | j)``.
        device_name: The device's name (``ideal`` for a noiseless simulator).
        ideal: No noise at all: nothing to calibrate or mitigate.
        provenance: Per quantity (``target_errors``, ``readout_confusion``), ``reported`` or
            ``measured``; plus ``record`` (the applied record's path) and ``record_created``.
        record: The applied calibration record (None: the device as it reports itself).
        source: Where the applied record came from (path, SHA-256, which rule chose it).
    """

    target: Target
    confusions: np.ndarray
    device_name: str
    ideal: bool = False
    provenance: dict[str, str] = field(default_factory=dict)
    record: QuantumRecord | None = None
    source: RecordSource | None = None

    @classmethod
    def reported(
        cls, target: Target, confusions: np.ndarray | None, device_name: str, *, ideal: bool
    ) -> HardwareTruth:
        """The truth as the device reports it (no calibration record)."""
        conf = symmetric_confusions(target) if confusions is None else np.asarray(confusions)
        if ideal:
            conf = np.tile(np.eye(2), (target.num_qubits or 0, 1, 1))
        return cls(
            target,
            np.asarray(conf, dtype=np.float64),
            device_name,
            ideal,
            {"target_errors": "reported", "readout_confusion": "reported"},
        )

    # -- what it says ---------------------------------------------------------------------

    @property
    def num_qubits(self) -> int:
        """Physical qubits."""
        return int(self.target.num_qubits or 0)

    def edges(self) -> list[tuple[int, int]]:
        """Undirected coupling edges, sorted (empty for all-to-all)."""
        cmap = self.target.build_coupling_map()
        if cmap is None:
            return []
        return sorted({tuple(sorted(e)) for e in cmap.get_edges()})  # type: ignore[misc]

    def confusions_for(self, qubits: Sequence[int]) -> list[np.ndarray]:
        """The confusion matrix of each physical qubit in ``qubits``."""
        return [np.array(self.confusions[int(q)]) for q in qubits]

    def error(self, name: str, qargs: tuple[int, ...]) -> float:
        """The Target's error of ``name`` on ``qargs`` (0 where none is reported)."""
        return target_error(self.target, name, qargs)

    def structure(self) -> dict[str, Any]:
        """What the fingerprint hashes: name, qubits, coupling, instruction names."""
        cmap = self.target.build_coupling_map()
        edges: Any = "all-to-all" if cmap is None else [list(e) for e in self.edges()]
        return {
            "kind": "quantum",
            "device": self.device_name,
            "num_qubits": self.num_qubits,
            "edges": edges,
            "operations": sorted(self.target.operation_names),
        }

    @property
    def fingerprint(self) -> str:
        """SHA-256 of :meth:`structure` (stable under drifting error numbers)."""
        text = json.dumps(self.structure(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode("utf-8")).hexdigest()

    # -- records --------------------------------------------------------------------------

    def with_record(
        self, record: QuantumRecord, source: RecordSource | None = None
    ) -> HardwareTruth:
        """A new truth with a record's measured errors and confusions.

        Only qubits the record *measured* get its confusions; the others keep this truth's.
        ``source`` says where the record came from (default: in memory).
        """
        if self.ideal:
            raise ConfigError(
                "an ideal simulator has no noise to calibrate: a calibration record needs a "
                "noisy device (set the profile's device)"
            )
        target = calibrated_target(self.target, record)
        conf = np.array(self.confusions, copy=True)
        measured = record.measured_readout_qubits()
        for q in measured:
            conf[q] = np.asarray(record.readout_confusion[q], dtype=np.float64)
        source = source or RecordSource.in_memory(record)
        measured_gates = record.sources.get("gate_errors") == "measured"
        provenance = {
            "target_errors": "measured" if measured_gates else "reported",
            "readout_confusion": "measured" if measured else "reported",
            "record": source.path,
            "record_created": record.created,
        }
        return HardwareTruth(target, conf, self.device_name, False, provenance, record, source)

    def record_fields(self) -> dict[str, Any]:
        """The device description a quantum calibration record starts from (as reported).

        Raises:
            ConfigError: an ideal device (nothing to calibrate).
        """
        if self.ideal or self.target.build_coupling_map() is None:
            raise ConfigError(
                f"{self.device_name} is an ideal device (no coupling map, no noise): there is "
                "nothing to calibrate; calibrate a noisy profile such as aer-noisy"
            )
        t, n, edges = self.target, self.num_qubits, self.edges()
        fields: dict[str, Any] = {
            "num_qubits": n,
            "coupling_map": [list(e) for e in edges],
            "readout_confusion": [np.asarray(m, dtype=float).tolist() for m in self.confusions],
            "gate_errors": {},
            "gate_durations": {},
        }
        for name in ("sx", "x"):
            if name in t.operation_names:
                fields["gate_errors"][name] = [self.error(name, (q,)) for q in range(n)]
        g2 = two_qubit_gate(t)
        if g2 is not None:
            fields["gate_errors"][g2] = {
                f"{a}-{b}": self.error(g2, (a, b) if (a, b) in t[g2] else (b, a)) for a, b in edges
            }
        for name, label in (("sx", "sx"), (g2, "cx"), ("measure", "measure")):
            if name and name in t.operation_names:
                durs = [p.duration for p in t[name].values() if p is not None and p.duration]
                if durs:
                    fields["gate_durations"][label] = float(np.median(durs))
        qp = t.qubit_properties
        if qp is not None and all(p is not None and p.t1 and p.t2 for p in qp):
            fields["t1"] = [float(p.t1) for p in qp]
            fields["t2"] = [float(p.t2) for p in qp]
        return fields
