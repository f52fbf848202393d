"""Device descriptions for the noisy simulator: the default device, fake devices, calibrations.

Every device is a Qiskit ``Target`` behind a ``BackendV2`` (:class:`TargetBackend`), plus
per-qubit readout confusion matrices. The Aer noise model is built *from* that backend
(``NoiseModel.from_backend``: depolarising gate errors and thermal relaxation from the Target)
with the readout confusions set by ``add_readout_error``, so the transpiler's noise-adaptive
layout and the simulator's noise come from the same data.

The default device (:func:`default_device`) is a 10-qubit ring with one chord, the smallest
heavy-hex-like graph where a 6-qubit chain has many placements that differ in quality: error
rates are drawn (seeded) from realistic ranges, and one qubit (:data:`BAD_QUBIT`) and one edge
(:data:`BAD_EDGE`) are made deliberately bad, so that a good layout must avoid them.

A *calibration record* (JSON, written by the calibration job) describes a device as::

    {"num_qubits": N,
     "coupling_map": [[a, b], ...],                    # directed or one direction per edge
     "readout_confusion": [[[p00, p01], [p10, p11]], ...],   # per qubit, M[i][j] = P(i | j)
     "gate_errors": {"sx": [...], "x": [...], "cx": {"a-b": e, ...}},   # optional
     "gate_durations": {"sx": seconds, "cx": seconds, "measure": seconds},  # optional
     "t1": [...], "t2": [...]}                         # optional, seconds
"""

from __future__ import annotations

import copy
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from qiskit.circuit import Measure, Parameter
from qiskit.circuit.library import CXGate, RZGate, SXGate, XGate
from qiskit.providers import BackendV2, Options, QubitProperties
from qiskit.transpiler import InstructionProperties, Target

from qnm_hw.core.atomic import read_regular
from qnm_hw.core.errors import ConfigError, FileFormatError
from qnm_hw.core.parsing import loads_json

#: Largest calibration record read as a device description (the record reader's bound).
MAX_DEVICE_RECORD_BYTES = 8 << 20

DEFAULT_NUM_QUBITS = 10
DEFAULT_EDGES: tuple[tuple[int, int], ...] = tuple((i, (i + 1) % 10) for i in range(10)) + ((0, 5),)
BAD_QUBIT = 7
BAD_EDGE = (2, 3)
DEFAULT_SEED = 20240611


class TargetBackend(BackendV2):
    """A ``BackendV2`` that only exposes a Target (so Aer can build a noise model from it)."""

    def __init__(self, target: Target, name: str) -> None:
        super().__init__(name=name, description=f"Target-only device {name}")
        self._target = target

    @property
    def target(self) -> Target:
        """The device's Target."""
        return self._target

    @property
    def max_circuits(self) -> None:
        """No limit."""
        return None

    @classmethod
    def _default_options(cls) -> Options:
        return Options()

    def run(self, run_input, **options):  # noqa: D102 - executed through AerSimulator
        raise NotImplementedError("run circuits on this device through qnm_hw's AerBackend")


@dataclass(frozen=True)
class Device:
    """A device: its BackendV2 (Target) and the readout confusion of every qubit.

    Attributes:
        backend: The device (``backend.target`` is the hardware truth).
        confusions: ``[num_qubits, 2, 2]``, ``M[q][i, j] = P(read i | prepared j)``.
    """

    backend: BackendV2
    confusions: np.ndarray

    @property
    def target(self) -> Target:
        """The device's Target."""
        return self.backend.target


def build_target(
    num_qubits: int,
    edges: Sequence[tuple[int, int]],
    *,
    sx_error: Sequence[float],
    cx_error: dict[tuple[int, int], float],
    readout_error: Sequence[float],
    t1: Sequence[float] | None = None,
    t2: Sequence[float] | None = None,
    cx_duration: dict[tuple[int, int], float] | None = None,
    sx_duration: float = 35.5e-9,
    measure_duration: float = 1.2e-6,
) -> Target:
    """A Target with basis ``rz, sx, x, cx, measure`` and the given per-instruction errors."""
    qprops = None
    if t1 is not None and t2 is not None:
        qprops = [
            QubitProperties(t1=float(a), t2=float(b), frequency=5.0e9)
            for a, b in zip(t1, t2, strict=True)
        ]
    target = Target(num_qubits=num_qubits, dt=2.2222e-10, qubit_properties=qprops)
    q1 = {
        (q,): InstructionProperties(duration=sx_duration, error=float(sx_error[q]))
        for q in range(num_qubits)
    }
    target.add_instruction(SXGate(), q1)
    target.add_instruction(XGate(), dict(q1))
    target.add_instruction(
        RZGate(Parameter("theta")),
        {(q,): InstructionProperties(duration=0.0, error=0.0) for q in range(num_qubits)},
    )
    cx_props = {}
    for a, b in edges:
        for e in ((a, b), (b, a)):
            err = cx_error.get(e, cx_error.get((e[1], e[0])))
            dur = (cx_duration or {}).get(e, (cx_duration or {}).get((e[1], e[0]), 3.5e-7))
            cx_props[e] = InstructionProperties(duration=dur, error=float(err))
    target.add_instruction(CXGate(), cx_props)
    target.add_instruction(
        Measure(),
        {
            (q,): InstructionProperties(duration=measure_duration, error=float(readout_error[q]))
            for q in range(num_qubits)
        },
    )
    return target


def default_device(seed: int = DEFAULT_SEED) -> Device:
    """The default noisy device (see module docstring); deterministic for a given seed."""
    rng = np.random.default_rng(seed)
    n = DEFAULT_NUM_QUBITS
    sx = rng.uniform(1.5e-4, 6e-4, n)
    ro = rng.uniform(0.012, 0.04, n)
    t1 = rng.uniform(90e-6, 220e-6, n)
    t2 = np.minimum(rng.uniform(60e-6, 180e-6, n), 2 * t1)
    cx = {e: float(rng.uniform(4e-3, 1.4e-2)) for e in DEFAULT_EDGES}
    cx_dur = {e: float(rng.uniform(2.6e-7, 4.6e-7)) for e in DEFAULT_EDGES}
    # The deliberately bad qubit and edge: a layout that uses them pays visibly.
    sx[BAD_QUBIT] = 4e-3
    ro[BAD_QUBIT] = 0.2
    t1[BAD_QUBIT], t2[BAD_QUBIT] = 25e-6, 20e-6
    for e in DEFAULT_EDGES:
        if BAD_QUBIT in e:
            cx[e] = 0.06
    cx[BAD_EDGE] = 0.1
    target = build_target(
        n,
        DEFAULT_EDGES,
        sx_error=sx,
        cx_error=cx,
        readout_error=ro,
        t1=t1,
        t2=t2,
        cx_duration=cx_dur,
    )
    # Readout is asymmetric on real devices (relaxation during readout turns 1 into 0):
    # P(0|1) = 1.4 e, P(1|0) = 0.6 e, averaging to the Target's measure error e.
    conf = np.stack([[[1 - 0.6 * e, 1.4 * e], [0.6 * e, 1 - 1.4 * e]] for e in ro])
    return Device(TargetBackend(target, "qnm_default_10q"), conf)


def fake_device(name: str) -> Device:
    """A ``qiskit_ibm_runtime.fake_provider`` device by class name, e.g. ``FakeGuadalupeV2``."""
    try:
        from qiskit_ibm_runtime import fake_provider  # optional [ibm] extra
    except ImportError:
        raise ConfigError(
            f"device {name!r} needs qiskit-ibm-runtime (pip install 'qnm-hw[ibm]')"
        ) from None
    cls = getattr(fake_provider, name, None)
    if cls is None or not isinstance(cls, type):
        known = ", ".join(
            n for n in dir(fake_provider) if n.startswith("Fake") and n.endswith("V2")
        )
        raise ConfigError(f"unknown fake device {name!r}; known: {known}")
    return reported_device(cls())


def reported_device(backend: BackendV2) -> Device:
    """A device as its backend reports itself: readout confusions from the Target's measure errors.

    Symmetric, ``P(1|0) = P(0|1) = e`` per qubit, as Aer's ``NoiseModel.from_backend`` reads
    a Target; 0 where the Target gives none.
    """
    target = backend.target
    conf = []
    for q in range(target.num_qubits):
        props = target["measure"].get((q,)) if "measure" in target.operation_names else None
        e = float(props.error) if props is not None and props.error is not None else 0.0
        conf.append([[1 - e, e], [e, 1 - e]])
    return Device(backend, np.asarray(conf))


def _check_confusion(m: object, where: str) -> np.ndarray:
    arr = np.asarray(m, dtype=np.float64)
    if arr.shape != (2, 2) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise FileFormatError(
            f"{where}: a confusion matrix must be 2x2 non-negative, got {m!r:.60}"
        )
    if not np.allclose(arr.sum(axis=0), 1.0, atol=1e-6):
        raise FileFormatError(
            f"{where}: confusion matrix columns must sum to 1 (M[i][j] = P(read i | prepared j))"
        )
    return arr


def calibration_device(record: dict, source: str = "calibration record") -> Device:
    """A device from a calibration record dict (schema in the module docstring)."""
    try:
        n = int(record["num_qubits"])
        edges = [tuple(int(x) for x in e) for e in record["coupling_map"]]
        conf_raw = record["readout_confusion"]
    except (KeyError, TypeError, ValueError) as err:
        raise FileFormatError(
            f"{source}: needs num_qubits, coupling_map and readout_confusion ({err})"
        ) from None
    if len(conf_raw) != n:
        raise FileFormatError(
            f"{source}: readout_confusion needs {n} matrices, has {len(conf_raw)}"
        )
    conf = np.stack([_check_confusion(m, f"{source} qubit {q}") for q, m in enumerate(conf_raw)])
    errs = record.get("gate_errors", {})
    sx = errs.get("sx", [0.0] * n)
    cx_raw = errs.get("cx", {})
    cx = {}
    for a, b in edges:
        cx[(a, b)] = float(cx_raw.get(f"{a}-{b}", cx_raw.get(f"{b}-{a}", 0.0)))
    durations = record.get("gate_durations", {})
    # Readout error of the Target: the average misassignment of the confusion matrix.
    ro = [0.5 * (m[1, 0] + m[0, 1]) for m in conf]
    uniq = sorted({tuple(sorted(e)) for e in edges})
    try:
        target = build_target(
            n,
            uniq,
            sx_error=sx,
            cx_error=cx,
            readout_error=ro,
            t1=record.get("t1"),
            t2=record.get("t2"),
            sx_duration=float(durations.get("sx", 35.5e-9)),
            measure_duration=float(durations.get("measure", 1.2e-6)),
            cx_duration={e: float(durations.get("cx", 3.5e-7)) for e in uniq},
        )
    except (IndexError, TypeError, ValueError) as err:
        raise FileFormatError(f"{source}: inconsistent device description ({err})") from None
    return Device(TargetBackend(target, str(record.get("backend", "calibrated"))), conf)


def load_calibration_device(path: str | Path) -> Device:
    """Read a calibration record JSON file (never executes anything from it)."""
    p = Path(path)
    if not os.path.lexists(p):
        raise ConfigError(f"calibration record {p} does not exist; run the calibration job")
    raw = read_regular(p, MAX_DEVICE_RECORD_BYTES, "calibration record")
    record = loads_json(raw, f"calibration record {p}")
    if not isinstance(record, dict):
        raise FileFormatError(f"calibration record {p} must hold a JSON object")
    return calibration_device(record, str(p))


def resolve_device(spec: str) -> Device | None:
    """The device an Aer profile's ``device`` option names.

    ``"none"`` -> None, ``"default"`` -> :func:`default_device`, a ``Fake*`` name -> that fake
    device, a path ending in ``.json`` -> a calibration record.
    """
    if spec == "none":
        return None
    if spec == "default":
        return default_device()
    if spec.endswith(".json"):
        return load_calibration_device(spec)
    if spec.startswith("Fake"):
        return fake_device(spec)
    raise ConfigError(
        f"device {spec!r} is not 'none', 'default', a qiskit_ibm_runtime fake device name "
        "(e.g. 'FakeGuadalupeV2') or a calibration record path ending in .json"
    )


#: Largest gate or readout error a scaled device gets (a depolarising error stays a channel).
MAX_SCALED_ERROR = 0.5


def perturbed_device(
    device: Device, noise_scale: float = 1.0, readout_drift: float = 0.0
) -> Device:
    """``device`` with its errors grown, as a device drifts away from its calibration.

    Every gate and measurement error of the Target is multiplied by ``noise_scale`` (capped at
    :data:`MAX_SCALED_ERROR`), T1 and T2 are divided by it (relaxation grows alike), and each
    qubit's readout flip probabilities ``P(1|0)``, ``P(0|1)`` are multiplied by it, then raised
    by ``readout_drift`` (each capped at 0.5). The original device is left as it is: a backend
    that simulates the perturbed device while reporting the original one is a device whose
    noise changed without recalibration.

    Raises:
        ValueError: ``noise_scale`` not positive or ``readout_drift`` outside [0, 0.5].
    """
    if not noise_scale > 0 or not 0.0 <= readout_drift <= 0.5:
        raise ValueError("noise_scale must be > 0 and readout_drift in [0, 0.5]")
    target = copy.deepcopy(device.target)
    for name in target.operation_names:
        for qargs, props in list(target[name].items()):
            if props is None or not props.error:
                continue
            error = min(props.error * noise_scale, MAX_SCALED_ERROR)
            target.update_instruction_properties(
                name, qargs, InstructionProperties(duration=props.duration, error=error)
            )
    if target.qubit_properties is not None:
        target.qubit_properties = [
            QubitProperties(t1=q.t1 / noise_scale, t2=q.t2 / noise_scale, frequency=q.frequency)
            for q in target.qubit_properties
        ]
    conf = np.array(device.confusions, dtype=np.float64)
    flip = np.stack([conf[:, 1, 0], conf[:, 0, 1]], axis=1)  # P(1|0), P(0|1) per qubit
    flip = np.minimum(flip * noise_scale + readout_drift, 0.5)
    out = np.empty_like(conf)
    out[:, 1, 0], out[:, 0, 1] = flip[:, 0], flip[:, 1]
    out[:, 0, 0], out[:, 1, 1] = 1.0 - flip[:, 0], 1.0 - flip[:, 1]
    return Device(TargetBackend(target, f"{device.backend.name}-perturbed"), out)
