"""The quantum backend seam: one Target, one compile step, batched Primitives-V2-style execution.

A :class:`QuantumBackend` holds its hardware truth in one :class:`~.truth.HardwareTruth`
(Target with per-qubit and per-edge errors, readout confusions, provenance, fingerprint):
:attr:`~QuantumBackend.truth`, :attr:`~QuantumBackend.device_truth` (as the device reports it),
:meth:`~QuantumBackend.apply_record` (a calibration record's measurements; clears the compile
cache). Calibration jobs, recommendation and mitigation use only this base API. It exposes:

* :meth:`~QuantumBackend.compile`: noise-adaptive transpilation
  (``generate_preset_pass_manager(optimization_level, target=...)``: VF2Layout / VF2PostLayout
  score layouts by the Target's errors), cached per circuit template, so a parameterised ansatz
  is compiled once per backend and only bound per call. Measurements are added to the *logical*
  circuit before transpiling (measuring after transpiling onto a large device makes Aer's
  density-matrix method allocate the whole device).
* :meth:`~QuantumBackend.run_pubs`: Sampler PUBs ``(circuit, values [batch, P], shots)``, all
  executed as one job; :meth:`sample`, :meth:`sample_counts` and :meth:`probabilities` are
  one-PUB forms of it.
* expectation values (of a ``SparsePauliOp`` or a diagonal cost vector) and mitigated outcome
  distributions are the mitigation techniques' verbs with the backend as executor:
  ``Stack(Readout()).execute(backend, circuit, observable, values, shots=...)``
  for none (:mod:`qnm_hw.hardware.mitigation`); techniques build on this module, not the
  reverse (the backend's old ``expectation_result`` made the two import each other).

Implementations provide ``_device_truth`` and ``_run_counts`` (and ``_run_probabilities`` when
exact probabilities exist). Every public method validates its inputs (:mod:`.preprocess`) before any
compile or run.
"""

from __future__ import annotations

import abc
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pydantic
from numpy.typing import NDArray
from qiskit import QuantumCircuit
from qiskit.circuit import ParameterExpression
from qiskit.transpiler import StagedPassManager, Target, generate_preset_pass_manager

from qnm_hw.core.errors import ValidationError
from qnm_hw.core.registry import Backend, BackendOptions, Profile
from qnm_hw.hardware.quantum.preprocess import (
    Task,
    check_circuit,
    check_shots,
    check_task,
    coerce_pubs,
)
from qnm_hw.hardware.quantum.timing import JobClock, scaled_timeout_s
from qnm_hw.hardware.quantum.truth import HardwareTruth
from qnm_hw.hardware.record_schema import QuantumRecord
from qnm_hw.hardware.records import RecordSource


class QuantumOptions(BackendOptions):
    """Options shared by every quantum backend.

    Attributes:
        shots: Default shots per parameter set.
        seed: Seed of the backend's random stream (shot sampling, transpiler, folding); each
            call draws a fresh seed from it, so runs are reproducible and calls differ.
        optimization_level: Preset pass-manager level for :meth:`QuantumBackend.compile`.
        calibration: A calibration record (``qnm-hw calibrate``) applied to this backend's
            hardware truth when it is loaded: its measured readout confusions drive readout
            mitigation, its measured gate errors the noise-adaptive layout, its mitigation job
            ``mitigation = "auto"``. A relative path is looked up next to the profile, then in
            the shipped records. The user's own record of the profile (``qnm-hw calibrate``
            without ``--out``) and the run flag ``--calibration FILE`` come before it
            (:func:`qnm_hw.hardware.records.choose_record`).
        accept_stale_calibration: Use the record even if it was measured on another
            fingerprint or library version (otherwise refused).
    """

    shots: int = pydantic.Field(500, gt=0)
    seed: int | None = 1234
    optimization_level: int = pydantic.Field(3, ge=0, le=3)
    calibration: str | None = None
    accept_stale_calibration: bool = False


@dataclass(frozen=True)
class CompiledCircuit:
    """A logical circuit compiled onto a backend's Target.

    Attributes:
        logical: The logical circuit with its measurements (added if it had none).
        isa: The transpiled circuit (Target's gates and connectivity), with measurements.
        param_index: For each parameter of ``isa``, its column in the logical parameter order.
        measured_qubits: Physical qubit measured into each classical bit.
        layout: Physical qubit holding each logical qubit.
    """

    logical: QuantumCircuit
    isa: QuantumCircuit
    param_index: tuple[int, ...]
    measured_qubits: tuple[int, ...]
    layout: tuple[int, ...]

    @property
    def num_clbits(self) -> int:
        """Classical bits (outcomes have ``2**num_clbits`` values)."""
        return int(self.logical.num_clbits)

    def isa_values(self, values: NDArray[Any]) -> NDArray[Any]:
        """Reorder ``[batch, P]`` logical values into ``isa.parameters`` order."""
        return values[:, list(self.param_index)] if self.param_index else values[:, :0]


def _fingerprint(qc: QuantumCircuit) -> int:
    parts: list[object] = [qc.num_qubits, qc.num_clbits, qc.global_phase]
    for inst in qc.data:
        op = inst.operation
        params = tuple(
            p if isinstance(p, ParameterExpression) else repr(p) for p in getattr(op, "params", ())
        )
        parts.append(
            (
                op.name,
                params,
                tuple(qc.find_bit(q).index for q in inst.qubits),
                tuple(qc.find_bit(c).index for c in inst.clbits),
            )
        )
    return hash(tuple(parts))


def counts_to_dicts(counts: NDArray[Any], num_bits: int) -> list[dict[str, int]]:
    """Dense counts ``[batch, 2^m]`` to Qiskit-style dicts (qubit/clbit 0 rightmost)."""
    out = []
    for row in counts:
        nz = np.flatnonzero(row)
        out.append({format(int(i), f"0{num_bits}b"): int(row[i]) for i in nz})
    return out


class QuantumBackend(Backend):
    """Abstract quantum backend (see module docstring)."""

    kind: ClassVar[str] = "quantum"
    Options: ClassVar[type[BackendOptions]] = QuantumOptions
    #: Whether :meth:`probabilities` can return exact outcome probabilities.
    exact: ClassVar[bool] = False
    #: The validated options (an implementation's ``Options`` model, a QuantumOptions).
    options: QuantumOptions

    def __init__(self, profile: Profile, options: QuantumOptions) -> None:  # noqa: D107
        super().__init__(profile, options)
        self._compiled: dict[int, CompiledCircuit] = {}
        self._pm: StagedPassManager | None = None
        self._rng = np.random.default_rng(options.seed)
        self._device: HardwareTruth | None = None
        self._truth: HardwareTruth | None = None
        #: Wall time of this backend's recent jobs (:meth:`call_timeout_s`).
        self.job_clock = JobClock()

    # -- what implementations provide -------------------------------------------------------

    @abc.abstractmethod
    def _device_truth(self) -> HardwareTruth:
        """The hardware truth as the device reports it (called once, then cached)."""

    @abc.abstractmethod
    def _run_counts(
        self, items: Sequence[tuple[QuantumCircuit, NDArray[Any]]], shots: Sequence[int]
    ) -> list[NDArray[Any]]:
        """Run ISA circuits with ``[batch, P]`` values (``isa.parameters`` order) as one job.

        Returns:
            Per item, int64 counts ``[batch, 2^num_clbits]``.
        """

    def _run_probabilities(
        self, items: Sequence[tuple[QuantumCircuit, NDArray[Any]]]
    ) -> list[NDArray[Any]]:
        """Exact outcome probabilities per item, ``[batch, 2^num_clbits]``."""
        raise ValidationError(
            f"backend {self.name!r} gives sampled counts only, not exact probabilities; use "
            "sample()/sample_counts(), or the aer-statevector backend for exact probabilities"
        )

    # -- hardware truth (one object; see qnm_hw.hardware.quantum.truth) -----------------

    @property
    def device_truth(self) -> HardwareTruth:
        """The hardware truth as the device reports it, before any calibration record."""
        if self._device is None:
            self._device = self._device_truth()
        return self._device

    @property
    def truth(self) -> HardwareTruth:
        """The hardware truth in use: the device's, or the applied record's measurements."""
        return self._truth if self._truth is not None else self.device_truth

    @property
    def target(self) -> Target:
        """The Target circuits compile onto (with the applied record's errors, if any)."""
        return self.truth.target

    @property
    def record(self) -> QuantumRecord | None:
        """The applied calibration record (None: the device as it reports itself)."""
        return self.truth.record

    @property
    def calibration(self) -> RecordSource | None:
        """Where the applied record came from: path, SHA-256, the rule that chose it."""
        return self.truth.source

    def apply_record(self, record: QuantumRecord, source: RecordSource | None = None) -> None:
        """Use a (validated) calibration record from now on (Target errors, confusions).

        Clears the compile cache: layouts chosen on the old errors are chosen again.
        ``source``: where it came from (default: in memory).
        """
        self._set_truth(self.device_truth.with_record(record, source))

    def clear_record(self) -> None:
        """Go back to the device's reported truth (the compile cache is cleared)."""
        self._set_truth(None)

    def _set_truth(self, truth: HardwareTruth | None) -> None:
        self._truth = truth
        self._compiled.clear()
        self._pm = None

    def readout_confusions(self, qubits: Sequence[int]) -> list[NDArray[Any]]:
        """Per physical qubit, the 2x2 confusion ``M[i, j] = P(read i | prepared j)``."""
        return self.truth.confusions_for(qubits)

    def call_timeout_s(self, floor_s: float, experiments: int | None = None) -> float:
        """The timeout of a call of ``experiments`` experiments (None: like the recent jobs).

        ``floor_s`` (the configured timeout), or ten times the job time expected from this
        backend's own recent jobs where that is longer (:mod:`.timing`): a job that is slow
        here, not hung, is waited for.
        """
        return scaled_timeout_s(floor_s, self.job_clock.expected_s(experiments))

    def close(self) -> None:
        """Release sessions or connections (a no-op for simulators)."""

    def __enter__(self) -> QuantumBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- compile --------------------------------------------------------------------------

    @property
    def default_shots(self) -> int:
        """Shots used when a call gives none."""
        return int(self.options.shots)

    def next_seed(self) -> int:
        """A fresh seed from the backend's stream."""
        return int(self._rng.integers(0, 2**31 - 1))

    def rng_state(self) -> dict[str, Any]:
        """JSON-able state of the seed stream (checkpointed, so a resumed run draws the same)."""
        return dict(self._rng.bit_generator.state)

    def set_rng_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`rng_state` output."""
        self._rng.bit_generator.state = state

    def pass_manager(self) -> StagedPassManager:
        """The preset pass manager on this backend's Target (built once)."""
        if self._pm is None:
            seed = self.options.seed
            self._pm = generate_preset_pass_manager(
                optimization_level=self.options.optimization_level,
                target=self.target,
                seed_transpiler=seed,
            )
        return self._pm

    def compile(self, circuit: QuantumCircuit) -> CompiledCircuit:
        """Compile ``circuit`` onto the Target, measured, cached by its structure."""
        qc = check_circuit(circuit, self.target.num_qubits)
        key = _fingerprint(qc)
        hit = self._compiled.get(key)
        if hit is not None:
            return hit
        has_measure = any(inst.operation.name == "measure" for inst in qc.data)
        logical = qc if has_measure else qc.measure_all(inplace=False)
        isa = self.pass_manager().run(logical)
        measured = [-1] * logical.num_clbits
        for inst in isa.data:
            if inst.operation.name == "measure":
                measured[isa.find_bit(inst.clbits[0]).index] = isa.find_bit(inst.qubits[0]).index
        if isa.layout is not None:
            layout = tuple(isa.layout.final_index_layout())
        else:
            layout = tuple(range(qc.num_qubits))
        position = {p: i for i, p in enumerate(logical.parameters)}
        param_index = tuple(position[p] for p in isa.parameters)
        compiled = CompiledCircuit(logical, isa, param_index, tuple(measured), layout)
        self._compiled[key] = compiled
        return compiled

    # -- execution ------------------------------------------------------------------------

    def _execute(self, tasks: Sequence[Task]) -> list[NDArray[Any]]:
        compiled = [self.compile(t.circuit) for t in tasks]
        items = [(c.isa, c.isa_values(t.values)) for c, t in zip(compiled, tasks, strict=True)]
        if all(t.shots is None for t in tasks):
            return self._timed(items, lambda: self._run_probabilities(items))
        if any(t.shots is None for t in tasks):
            raise ValidationError("mix of exact and sampled PUBs: give every PUB shots, or none")
        shots = [int(t.shots) for t in tasks]  # type: ignore[arg-type]
        return self._timed(items, lambda: self._run_counts(items, shots))

    def _timed(
        self,
        items: Sequence[tuple[QuantumCircuit, NDArray[Any]]],
        job: Callable[[], list[NDArray[Any]]],
    ) -> list[NDArray[Any]]:
        """Run ``job()`` (one job of ``items``) and record its wall time if it succeeds."""
        start = time.perf_counter()
        out = job()
        self.job_clock.record(sum(len(vals) for _, vals in items), time.perf_counter() - start)
        return out

    def run_compiled(
        self, items: Sequence[tuple[QuantumCircuit, NDArray[Any]]], shots: Sequence[int]
    ) -> list[NDArray[Any]]:
        """Run already-compiled ISA circuits with ``[batch, P]`` values as one job.

        For mitigation code that builds its own ISA circuits (ZNE folds); values are in
        ``isa.parameters`` order.
        """
        for circ, vals in items:
            if circ.num_qubits > self.target.num_qubits or vals.shape[1] != circ.num_parameters:
                raise ValidationError("run_compiled needs ISA circuits with matching values")
        checked = [check_shots(s) for s in shots]
        return self._timed(items, lambda: self._run_counts(items, checked))

    def run_pubs(self, pubs: Sequence[object], *, shots: int | None = None) -> list[NDArray[Any]]:
        """Run Sampler PUBs as one job.

        Args:
            pubs: Each a circuit, ``(circuit,)``, ``(circuit, values)`` or
                ``(circuit, values, shots)``; values ``[batch, n_params]`` or ``[n_params]``.
            shots: Shots for PUBs that give none (default: the profile's ``shots``).

        Returns:
            Per PUB, int64 counts ``[batch, 2^num_clbits]`` (outcome index = integer value of
            the bitstring, clbit 0 least significant).
        """
        default = self.default_shots if shots is None else check_shots(shots)
        tasks = coerce_pubs(pubs, default, self.target.num_qubits)
        return self._execute(tasks)

    def sample_counts(
        self, circuit: QuantumCircuit, parameter_values: object = None, *, shots: int | None = None
    ) -> NDArray[Any]:
        """Dense counts ``[batch, 2^m]`` of one circuit for a batch of parameter sets (one job)."""
        shots = self.default_shots if shots is None else shots
        task = check_task(circuit, parameter_values, shots, self.target.num_qubits)
        return self._execute([task])[0]

    def sample(
        self, circuit: QuantumCircuit, parameter_values: object = None, *, shots: int | None = None
    ) -> list[dict[str, int]]:
        """Counts per parameter set as ``{bitstring: count}`` (qubit 0 rightmost), one job."""
        counts = self.sample_counts(circuit, parameter_values, shots=shots)
        return counts_to_dicts(counts, self.compile(circuit).num_clbits)

    def probabilities(
        self, circuit: QuantumCircuit, parameter_values: object = None
    ) -> NDArray[Any]:
        """Exact outcome probabilities ``[batch, 2^m]`` where the backend can give them."""
        task = check_task(circuit, parameter_values, None, self.target.num_qubits)
        if not self.exact:
            self._run_probabilities([])  # raises the backend's explanation
        return self._execute([task])[0]
