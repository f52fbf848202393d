"""Qiskit Aer backend: exact statevector, or a noisy device (default, fake, or calibrated).

Profiles ``aer-statevector`` and ``aer-noisy`` differ only by options:

* ``method``: Aer simulation method (``statevector`` for exact runs, ``density_matrix`` for noisy
  ones: one simulation per parameter set, then shots are sampled from it);
* ``device``: ``"none"`` (ideal, Aer's own Target), ``"default"`` (the built-in 10-qubit
  device of :mod:`.devices`), a ``qiskit_ibm_runtime.fake_provider`` class name, or a
  calibration record path (``.json``).

All parameter sets of a PUB go to Aer as one ``run`` with ``parameter_binds``, on a template
compiled once; exact probabilities use ``save_probabilities`` on the measured physical qubits,
with the readout confusion applied, so ``probabilities() == E[counts] / shots`` on every device.
Shots are drawn from those exact distributions (``sampling = "multinomial"``, the default, for
circuits measured only at the end), or by Aer itself (``sampling = "aer"``).
"""

from __future__ import annotations

import functools
import importlib.util
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
import pydantic
from qiskit import QuantumCircuit
from qiskit.circuit import Gate, Measure
from qiskit.quantum_info import Kraus, SuperOp
from qiskit.transpiler import Target
from qiskit_aer import AerSimulator
from qiskit_aer.noise import NoiseModel, QuantumError, ReadoutError
from qiskit_aer.noise.device import basic_device_gate_errors

try:  # the two parts basic_device_gate_errors composes: private, in qiskit-aer 0.17 and 0.18
    from qiskit_aer.noise.device.models import (
        _device_depolarizing_error,
        _device_thermal_relaxation_error,
    )
except ImportError:  # pragma: no cover - another qiskit-aer: its composed errors, made channels
    _device_depolarizing_error = _device_thermal_relaxation_error = None

from qnm_hw.core.errors import ValidationError
from qnm_hw.core.registry import Availability
from qnm_hw.hardware.quantum.backend import QuantumBackend, QuantumOptions
from qnm_hw.hardware.quantum.devices import Device, perturbed_device, resolve_device
from qnm_hw.hardware.quantum.truth import HardwareTruth


class AerOptions(QuantumOptions):
    """Options of :class:`AerBackend` (plus :class:`~.backend.QuantumOptions`).

    Attributes:
        method: Aer simulation method.
        device: ``none`` | ``default`` | a fake device name | a calibration record path.
        max_parallel_threads: Aer threads (0: Aer's default, all cores). The planner's 6-qubit
            circuits gain nothing from threads, and on a shared machine they contend.
        sampling: ``multinomial``: for circuits whose only measurements are final, run Aer
            once for the exact (noisy, readout-included) outcome distribution of every
            parameter set and draw the shots from it with numpy: the same distribution as
            Aer's own measurement sampling, at a fraction of the cost. ``aer``: let Aer sample
            the shots (always used for circuits with mid-circuit measurements).
        runtime_parameter_bind: Let Aer bind parameter arrays in C++ (same results, faster).
        fusion_threshold: Aer's gate-fusion threshold in qubits (None: Aer's default, 14 for
            statevector and 7 for density matrices, i.e. no fusion for the 6-qubit planner).
            Fusing the noisy gates into 2-qubit superoperators before the run halves the
            density-matrix time of the planner's circuits (measured: 160 -> 87 ms for 10
            parameter sets); the probabilities change by round-off only (max 5e-17).
        noise_scale: The simulated device's errors times this (gate and readout errors,
            1/T1, 1/T2; :func:`~.devices.perturbed_device`), while the backend still reports
            the device as it is: the device's noise grew and nobody recalibrated (readout
            mitigation and the layout keep using the calibrated values). 1: as calibrated.
        readout_drift: Added to each simulated readout flip probability (after the scale),
            likewise without recalibration. Both need a noisy ``device``.

    A calibration record (the base option ``calibration``) changes what this backend *uses*
    (readout confusions for mitigation, gate errors for the noise-adaptive layout); the
    simulated noise stays the ``device``'s.
    """

    method: Literal["statevector", "density_matrix", "automatic"] = "statevector"
    device: str = "none"
    max_parallel_threads: int = pydantic.Field(0, ge=0)
    sampling: Literal["multinomial", "aer"] = "multinomial"
    runtime_parameter_bind: bool = True
    fusion_threshold: int | None = pydantic.Field(None, ge=1)
    noise_scale: float = pydantic.Field(1.0, gt=0.0, le=100.0)
    readout_drift: float = pydantic.Field(0.0, ge=0.0, le=0.5)

    @pydantic.model_validator(mode="after")
    def _noisy_device(self) -> AerOptions:
        if self.device == "none" and (self.noise_scale != 1.0 or self.readout_drift != 0.0):
            raise ValueError(
                "noise_scale and readout_drift perturb a noisy device; device 'none' simulates "
                "no noise (use a device such as 'default', as aer-noisy does)"
            )
        return self


class SerialisedOnceNoiseModel(NoiseModel):
    """A :class:`NoiseModel` that Aer serialises once, not on every ``run``.

    ``AerSimulator.run`` hands its noise model to C++ as ``to_dict(serializable=True)``, a JSON
    round trip of every error, on each call (qiskit-aer issue #2379, open). For the planner's
    10-qubit device that round trip was 24 ms of a ~60 ms noisy run of 10 parameter sets
    (py-spy over a paper-preset run: 5.5 s of the worker's 20 s). The serialised form of an
    unchanged model is the same dict, so it is kept; every method that changes the model drops
    it, so a later ``run`` sees the change. Aer only reads the dict.
    """

    _serialised: dict | None = None

    def to_dict(self, serializable: bool = False) -> dict:
        """Aer's dict form; the serialisable one is computed once per state of the model."""
        if not serializable:
            return super().to_dict()
        if self._serialised is None:
            self._serialised = super().to_dict(serializable=True)
        return self._serialised

    def reset(self) -> None:  # noqa: D102 - NoiseModel's, dropping the kept dict
        self._serialised = None
        super().reset()

    def add_basis_gates(self, *args, **kwargs) -> None:  # noqa: D102
        self._serialised = None
        super().add_basis_gates(*args, **kwargs)

    def add_all_qubit_quantum_error(self, *args, **kwargs) -> None:  # noqa: D102
        self._serialised = None
        super().add_all_qubit_quantum_error(*args, **kwargs)

    def add_quantum_error(self, *args, **kwargs) -> None:  # noqa: D102
        self._serialised = None
        super().add_quantum_error(*args, **kwargs)

    def add_all_qubit_readout_error(self, *args, **kwargs) -> None:  # noqa: D102
        self._serialised = None
        super().add_all_qubit_readout_error(*args, **kwargs)

    def add_readout_error(self, *args, **kwargs) -> None:  # noqa: D102
        self._serialised = None
        super().add_readout_error(*args, **kwargs)


def restricted_target(target: Target, qubits: Collection[int]) -> Target:
    """``target`` with only the instructions that act within ``qubits`` (same qubit numbering).

    Qubit properties (T1, T2) and ``dt`` are kept; instructions without per-qubit properties
    (ideal or variadic ones, such as control flow) are dropped: they carry no error.
    """
    keep = set(qubits)
    sub = Target(
        num_qubits=target.num_qubits, dt=target.dt, qubit_properties=target.qubit_properties
    )
    for name in target.operation_names:
        op = target.operation_from_name(name)
        if isinstance(op, type):  # a variadic instruction: no per-qubit errors
            continue
        props = {
            qargs: p
            for qargs, p in target[name].items()
            if qargs is not None and p is not None and keep.issuperset(qargs)
        }
        if props:
            sub.add_instruction(op, props, name=name)
    return sub


def gate_channels(target: Target, thermal_relaxation: bool) -> list[tuple[str, tuple, SuperOp]]:
    """``basic_device_gate_errors(target=...)``'s errors as channels: ``(name, qubits, SuperOp)``.

    The same errors (qiskit-aer's own depolarising and thermal-relaxation parts, from the
    Target's errors, durations and T1/T2, at temperature 0), each part made a channel before
    the two are composed: qiskit-aer composes them as mixtures of circuits first (a two-qubit
    gate's 16 Paulis times 9 relaxation terms: 144 circuits, each then made a channel), which
    was three quarters of building an aer-noisy backend (1.3 of 1.5 s of CPU for the shipped
    10-qubit device, 0.3 s now; tests/hardware/quantum/test_quantum_aer_backend.py: equal to
    1e-12). A qiskit-aer without those two private functions gets its composed errors, made
    channels: the same channels, at the old cost.
    """
    if _device_depolarizing_error is None or _device_thermal_relaxation_error is None:
        composed = basic_device_gate_errors(target=target, thermal_relaxation=thermal_relaxation)
        return [(name, tuple(q), SuperOp(err)) for name, q, err in composed]
    errors = []
    for name, props in target.items():
        op = target.operation_from_name(name)
        if isinstance(op, Measure) or props is None:
            continue
        for qubits, p in props.items():
            if p is None:
                continue
            relax = None
            if thermal_relaxation and p.duration:
                qp = target.qubit_properties
                params = {q: (qp[q].t1, qp[q].t2, qp[q].frequency) for q in qubits}
                relax = _device_thermal_relaxation_error(
                    qubits=qubits, gate_time=p.duration, relax_params=params, temperature=0
                )
            depol = None
            if p.error and isinstance(op, Gate):
                depol = _device_depolarizing_error(
                    qubits=qubits, error_param=p.error, relax_error=relax
                )
            parts = [SuperOp(e) for e in (depol, relax) if e]
            if parts:
                errors.append((name, qubits, functools.reduce(SuperOp.compose, parts)))
    return errors


def noise_model_from_device(
    device: Device,
    *,
    as_kraus: bool = True,
    serialise_once: bool = True,
    qubits: Collection[int] | None = None,
) -> NoiseModel:
    """The Aer noise model of a device: what ``NoiseModel.from_backend`` builds, plus readout.

    Gate errors (depolarising composed with thermal relaxation, from the Target's errors,
    durations and T1/T2) come from ``qiskit_aer.noise.device.basic_device_gate_errors``, the
    function ``NoiseModel.from_backend`` uses. With ``as_kraus`` each error is stored as a single
    Kraus channel: the same channel, but Aer otherwise re-parses the mixture-of-circuits form on
    every ``run`` (measured here: 170 ms of a 240 ms noisy run of 10 parameter sets); and with
    ``serialise_once`` the model is a :class:`SerialisedOnceNoiseModel`, which Aer serialises
    once (without it, Aer's own class holding the same errors: the lever's other side in
    ``bench/levers_bench.py``). Readout errors are the device's confusion matrices, set with
    ``add_readout_error``.

    With ``qubits``, only the errors of instructions acting within those qubits (and their
    readout): a circuit that acts only on them sees the same noise, and a large device's model
    costs what its used part costs (FakeTorino's 133 qubits as Kraus channels: 28 s of CPU; the
    planner's 6: under 1 s). The Kraus channels come from :func:`gate_channels`.
    """
    target = device.target
    # Without T1/T2 (a calibration record may omit them) there is no thermal relaxation.
    relax = target.qubit_properties is not None
    if not as_kraus and qubits is None:
        nm = NoiseModel.from_backend(device.backend, readout_error=False, thermal_relaxation=relax)
    else:
        basis = [
            n for n in target.operation_names if isinstance(target.operation_from_name(n), Gate)
        ]
        source = target if qubits is None else restricted_target(target, qubits)
        cls = SerialisedOnceNoiseModel if serialise_once else NoiseModel
        nm = cls(basis_gates=basis)
        if as_kraus:
            errors = [(n, q, QuantumError(Kraus(ch))) for n, q, ch in gate_channels(source, relax)]
        else:
            errors = basic_device_gate_errors(target=source, thermal_relaxation=relax)
        for name, qargs, err in errors:
            nm.add_quantum_error(err, name, qargs)
    for q in range(len(device.confusions)) if qubits is None else sorted(qubits):
        # Aer's ReadoutError rows are the prepared state: row j = P(read . | j) = M[:, j].
        nm.add_readout_error(ReadoutError(np.asarray(device.confusions[q]).T), [q])
    return nm


def _apply_confusion(probs: np.ndarray, confusions: Sequence[np.ndarray]) -> np.ndarray:
    """``(M_{m-1} (x) ... (x) M_0) p`` for each row of ``probs [B, 2^m]``."""
    m = len(confusions)
    t = probs.reshape((probs.shape[0],) + (2,) * m)
    for bit, mat in enumerate(confusions):
        axis = m - bit  # C-order reshape: the last axis is bit 0
        t = np.moveaxis(np.tensordot(mat, t, axes=([1], [axis])), 0, axis)
    return t.reshape(probs.shape)


class AerBackend(QuantumBackend):
    """Qiskit Aer simulator behind the :class:`QuantumBackend` interface."""

    Options: ClassVar[type[AerOptions]] = AerOptions  # type: ignore[assignment]
    exact: ClassVar[bool] = True

    @classmethod
    def availability(cls, options: AerOptions) -> Availability:  # type: ignore[override]
        """Aer importable; a fake device needs qiskit-ibm-runtime; a record must exist."""
        if importlib.util.find_spec("qiskit_aer") is None:
            return Availability(False, "needs qiskit-aer (pip install qiskit-aer)")
        dev = options.device
        if dev.startswith("Fake") and importlib.util.find_spec("qiskit_ibm_runtime") is None:
            return Availability(
                False, f"device {dev} needs qiskit-ibm-runtime (pip install 'qnm-hw[ibm]')"
            )
        if dev.endswith(".json") and not Path(dev).is_file():
            return Availability(
                False, f"calibration record {dev} does not exist; run the calibration job first"
            )
        return Availability(True)

    def __init__(self, profile, options: AerOptions) -> None:  # noqa: D107
        super().__init__(profile, options)

        self.device: Device | None = resolve_device(options.device)
        sim_opts = {"method": options.method}
        if options.max_parallel_threads:
            sim_opts["max_parallel_threads"] = options.max_parallel_threads
        if options.runtime_parameter_bind:
            sim_opts["runtime_parameter_bind_enable"] = True
        if options.fusion_threshold is not None:
            sim_opts["fusion_threshold"] = options.fusion_threshold
        if self.device is None:
            self.noise_model = None
            self.simulator = AerSimulator(**sim_opts)
            self._sim_target = self.simulator.target
        else:
            # What is simulated: the device, or the device drifted (noise_scale, readout_drift)
            # while the backend keeps reporting self.device (no recalibration).
            self._simulated = self.device
            if options.noise_scale != 1.0 or options.readout_drift != 0.0:
                self._simulated = perturbed_device(
                    self.device, options.noise_scale, options.readout_drift
                )
            self.noise_model = noise_model_from_device(self._simulated)
            nm = self.noise_model
            self.simulator = AerSimulator(noise_model=nm, **sim_opts)
            self._sim_target = self.device.target
        self._prob_variants: dict[int, tuple[QuantumCircuit, QuantumCircuit | None]] = {}

    def _device_truth(self) -> HardwareTruth:
        """The device's Target and confusions; the ideal simulator's Target, noiseless."""
        if self.device is None:
            return HardwareTruth.reported(self._sim_target, None, "ideal", ideal=True)
        name = str(self.device.backend.name)
        return HardwareTruth.reported(self._sim_target, self.device.confusions, name, ideal=False)

    def _simulated_confusions(self, qubits: Sequence[int]) -> list[np.ndarray]:
        """The readout noise the simulator applies (the device's, whatever record is used)."""
        assert self.device is not None
        return [np.array(self._simulated.confusions[q]) for q in qubits]

    # -- execution ------------------------------------------------------------------------

    @staticmethod
    def _binds(items: Sequence[tuple[QuantumCircuit, np.ndarray]]) -> tuple[list, list[int]]:
        binds, sizes = [], []
        for circ, vals in items:
            if circ.num_parameters:
                binds.append({p: vals[:, i] for i, p in enumerate(circ.parameters)})
                sizes.append(vals.shape[0])
            else:
                binds.append({})
                sizes.append(1)
        return binds, sizes

    def _run(self, circuits: list[QuantumCircuit], binds: list, shots: int):
        kwargs = {"shots": shots, "seed_simulator": self.next_seed()}
        if any(binds):
            kwargs["parameter_binds"] = binds
        result = self.simulator.run(circuits, **kwargs).result()
        if not result.success:
            raise RuntimeError(f"Aer run failed: {result.status}")
        return result

    def _run_counts(
        self, items: Sequence[tuple[QuantumCircuit, np.ndarray]], shots: Sequence[int]
    ) -> list[np.ndarray]:
        if self.options.sampling == "multinomial" and all(
            self._probability_variant(c) is not None for c, _ in items
        ):
            probs = self._run_probabilities(items)
            out = []
            for p, s in zip(probs, shots, strict=True):
                p = np.clip(p, 0.0, None)
                out.append(self._rng.multinomial(s, p / p.sum(axis=1, keepdims=True)))
            return out
        return self._run_aer_counts(items, shots)

    def _run_aer_counts(
        self, items: Sequence[tuple[QuantumCircuit, np.ndarray]], shots: Sequence[int]
    ) -> list[np.ndarray]:
        out: list[np.ndarray | None] = [None] * len(items)
        # One Aer run per distinct shot count (normally one).
        for s in sorted(set(shots)):
            idx = [i for i, v in enumerate(shots) if v == s]
            sub = [items[i] for i in idx]
            binds, sizes = self._binds(sub)
            result = self._run([c for c, _ in sub], binds, s)
            exp = 0
            for i, (circ, _), size in zip(idx, sub, sizes, strict=True):
                dense = np.zeros((size, 2**circ.num_clbits), dtype=np.int64)
                for b in range(size):
                    counts = result.results[exp].data.counts
                    for key, value in counts.items():
                        dense[b, int(key, 16)] = value
                    exp += 1
                out[i] = dense
        return out  # type: ignore[return-value]

    def _probability_variant(self, isa: QuantumCircuit) -> QuantumCircuit | None:
        """``isa`` with final measurements replaced by ``save_probabilities``, or None.

        None means the circuit measures mid-circuit, so it has no single exact distribution.
        """
        hit = self._prob_variants.get(id(isa))
        if hit is not None and hit[0] is isa:
            return hit[1]
        measured = [-1] * isa.num_clbits
        body: QuantumCircuit | None = isa.copy_empty_like()
        done: set[int] = set()
        for inst in isa.data:
            qubits = [isa.find_bit(q).index for q in inst.qubits]
            name = inst.operation.name
            if name == "measure":
                measured[isa.find_bit(inst.clbits[0]).index] = qubits[0]
                done.add(qubits[0])
            elif name == "barrier":
                body.append(inst)
            elif done.intersection(qubits) or inst.clbits or name == "reset":
                body = None  # an operation after a measurement, or classical control
                break
            else:
                body.append(inst)
        if body is not None:
            if any(q < 0 for q in measured):
                body = None
            else:
                body.save_probabilities(measured, label="probabilities")
        self._prob_variants[id(isa)] = (isa, body)
        return body

    def _run_probabilities(
        self, items: Sequence[tuple[QuantumCircuit, np.ndarray]]
    ) -> list[np.ndarray]:
        variants = [self._probability_variant(c) for c, _ in items]
        if any(v is None for v in variants):
            raise ValidationError(
                "exact probabilities need a circuit whose only measurements are final; "
                "use sample() for circuits with mid-circuit measurements"
            )
        binds, sizes = self._binds(items)
        result = self._run(variants, binds, 1)
        out, exp = [], 0
        for (circ, _), size in zip(items, sizes, strict=True):
            probs = np.stack(
                [np.asarray(result.data(exp + b)["probabilities"]) for b in range(size)]
            )
            exp += size
            if self.device is not None:
                measured = [-1] * circ.num_clbits
                for inst in circ.data:
                    if inst.operation.name == "measure":
                        measured[circ.find_bit(inst.clbits[0]).index] = circ.find_bit(
                            inst.qubits[0]
                        ).index
                probs = _apply_confusion(probs, self._simulated_confusions(measured))
            out.append(probs)
        return out
