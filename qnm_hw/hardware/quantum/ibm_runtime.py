"""IBM Quantum through qiskit-ibm-runtime (optional extra ``ibm``), behind ``QuantumBackend``.

Circuits are compiled here (noise-adaptive, on the device's own Target) and run with the
runtime's *executor-based* Sampler (``qiskit_ibm_runtime.executor_sampler.Sampler``; unlike the
legacy ``SamplerV2`` it applies its options in local testing mode too) in job, Batch or Session
mode. Mitigation (readout, ZNE) is applied client-side by :mod:`qnm_hw.hardware.mitigation` from the
counts, the same way as on Aer, with readout confusions taken from the device Target.

* Offline, ``local_fake_backend = "FakeManilaV2"`` (any ``qiskit_ibm_runtime.fake_provider``
  class) runs the same code path in the runtime's local testing mode: that is what the tests run.
  The mode the runtime's primitives get there is a :class:`LocalSimulator`, an ``AerSimulator``
  built once from the fake device (the runtime accepts one in place of the device, and would
  otherwise build one, 7 s of CPU for FakeTorino, for every job), with the fake device's noise
  on the qubits the circuits use (:class:`LocalSimulator`).
* With an account, the token comes from ``QISKIT_IBM_TOKEN`` or Qiskit's saved account
  (``QiskitRuntimeService.save_account``); it is never logged, recorded or put in an error.
* Missing package, missing account and no network each raise :class:`BackendUnavailable` with a
  message of their own (the runtime reports a network failure as ``InvalidAccountError``, "check
  your token"; we report the real cause).
* Every job id is appended to the journal (``journal`` option) *before* waiting for the
  result, so the jobs of a crashed run can be found (:meth:`recorded_jobs`) in the account's
  job list instead of paid for again.
"""

from __future__ import annotations

import copy
import datetime as _dt
import importlib.util
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
from qiskit import QuantumCircuit
from qiskit.providers import BackendV2
from qiskit_aer import AerSimulator

from qnm_hw.core.atomic import read_regular, refuse_special, write_atomic
from qnm_hw.core.errors import BackendUnavailable, ConfigError, UserError
from qnm_hw.core.parsing import loads_json, loads_json_lines
from qnm_hw.core.registry import Availability
from qnm_hw.hardware.quantum.aer import noise_model_from_device
from qnm_hw.hardware.quantum.backend import QuantumBackend, QuantumOptions
from qnm_hw.hardware.quantum.devices import Device, reported_device
from qnm_hw.hardware.quantum.truth import HardwareTruth

INSTALL_HINT = "pip install 'qnm-hw[ibm]'"
ACCOUNT_HINT = (
    "set QISKIT_IBM_TOKEN or save an account with QiskitRuntimeService.save_account(...); "
    "or try the same path offline, no account, on a fake IBM device: --quantum ibm-local"
)
DEFAULT_ACCOUNT_FILE = Path.home() / ".qiskit" / "qiskit-ibm.json"


class IBMRuntimeOptions(QuantumOptions):
    """Options of :class:`IBMRuntimeBackend` (plus :class:`~.backend.QuantumOptions`).

    Attributes:
        channel: Runtime channel.
        instance: Instance CRN or name (None: the account's default).
        backend_name: Device name (None: the least busy operational device).
        local_fake_backend: A ``qiskit_ibm_runtime.fake_provider`` class name: local testing
            mode, offline, no account needed.
        mode: ``job`` (one job per call), ``batch`` or ``session``.
        journal: JSON-lines file where job ids are recorded before waiting.
        account_file: Qiskit account file (default ``~/.qiskit/qiskit-ibm.json``).
        result_timeout_s: Longest wait for one job's result (None: no limit).
    """

    channel: str = "ibm_quantum_platform"
    instance: str | None = None
    backend_name: str | None = None
    local_fake_backend: str | None = None
    mode: Literal["job", "batch", "session"] = "batch"
    journal: str | None = None
    account_file: str | None = None
    result_timeout_s: float | None = None


def _redact(text: str, secret: str | None) -> str:
    if secret:
        text = text.replace(secret, "***")
    return text


def _is_network_failure(err: BaseException) -> bool:
    seen: set[int] = set()
    cur: BaseException | None = err
    while cur is not None and id(cur) not in seen:
        seen.add(id(cur))
        names = {cls.__name__ for cls in type(cur).__mro__}
        if names & {
            "ConnectionError",
            "NameResolutionError",
            "MaxRetryError",
            "Timeout",
            "ConnectTimeout",
            "NewConnectionError",
            "gaierror",
        }:
            return True
        cur = cur.__cause__ or cur.__context__
    return False


#: Largest job journal read (a job id line is ~200 bytes: 80 000 jobs).
MAX_JOURNAL_BYTES = 16 << 20


def read_journal(path: Path) -> list[dict[str, Any]]:
    """The entries of a job journal ([] when there is none yet), read bounded.

    The journal is rewritten (atomically) with every job, so it must be a journal of ours: a
    regular file (never a symbolic link, FIFO or device, ``lstat``), at most
    :data:`MAX_JOURNAL_BYTES`, each line a JSON object with a ``job_id``. Anything else (a
    user's file named by mistake or by a hostile profile) is refused, never appended to.

    Raises:
        ConfigError: the path holds something that is not a job journal.
    """
    if not os.path.lexists(path):
        return []
    try:
        refuse_special(path, "IBM job journal")
        raw = read_regular(path, MAX_JOURNAL_BYTES, "IBM job journal", ConfigError)
        where = f"IBM job journal {path} (not a job journal: refused)"
        entries = loads_json_lines(raw, where, ConfigError)  # a torn last line: dropped
    except UserError as err:
        raise ConfigError(f"journal: {err}") from None
    if not all(isinstance(e, dict) and isinstance(e.get("job_id"), str) for e in entries):
        raise ConfigError(
            f"journal {path} is not a job journal (a line is not a job entry); refused, never "
            "appended to: name a new file or an existing journal"
        )
    return entries


def _fake_device(name: str) -> Any:
    """The fake-provider device ``name`` names, built and checked at set-up.

    Only a device: a class of ``qiskit_ibm_runtime.fake_provider`` that builds a BackendV2
    with qubits and a Target. Anything else there (``FakeProviderForBackendV2``, the abstract
    ``FakeBackendV2``) is a ConfigError now, not a run whose every quantum call fails over to
    the prior (failover is for faults during a run).
    """
    from qiskit_ibm_runtime import fake_provider  # optional [ibm] extra

    cls = getattr(fake_provider, name, None) if name.isidentifier() else None
    why = "is not a qiskit_ibm_runtime.fake_provider class"
    if isinstance(cls, type) and not issubclass(cls, BackendV2):
        why = "is a fake_provider class but not a device (not a BackendV2)"
    device = None
    if isinstance(cls, type) and issubclass(cls, BackendV2):
        try:
            device = cls()
            if device.target is None or device.num_qubits < 1:
                device, why = None, "builds a backend without qubits or a Target"
        except Exception as err:  # an abstract or broken class: say which
            why = f"cannot be built as a device ({type(err).__name__}: {str(err)[:120]})"
    if device is None:
        raise ConfigError(
            f"local_fake_backend {name!r} {why}; name a fake device such as FakeManilaV2 or "
            "FakeTorino"
        )
    return device


#: Aer options of the local-mode simulator: the runtime's own choice of method (``automatic``
#: picks the density matrix for the planner's few noisy qubits and many shots, statevector
#: trajectories for circuits too wide for one), with aer-noisy's measured levers (AerOptions):
#: one thread, noisy gates fused into 2-qubit superoperators, parameters bound in C++.
LOCAL_SIMULATOR_OPTIONS: dict[str, Any] = {
    "method": "automatic",
    "max_parallel_threads": 1,
    "fusion_threshold": 1,
    "runtime_parameter_bind_enable": True,
}


class LocalSimulator(AerSimulator):
    """The local testing mode's simulator of a fake device: built once, used for every job.

    ``AerSimulator.from_backend(device, noise_model=...)``: the device's Target (so the ISA
    circuits and the runtime's checks see the device), and a noise model that holds the
    device's errors (the channels ``NoiseModel.from_backend`` builds, as Kraus maps, readout
    included) on the qubits the circuits act on, grown by :meth:`cover` when a circuit acts on
    new ones. A circuit sees the same noise as under the whole device's model, which would cost
    28 s of CPU for FakeTorino (the runtime's own model: 7 s, built again for every job).

    The runtime deep-copies the simulator for every job (to set its seed without touching
    ours). A copy here has options of its own and shares the rest (Target, properties,
    configuration, noise model): nothing in a job changes them, and copying FakeTorino's took
    70 ms, more than the whole planner job.
    """

    @classmethod
    def for_device(cls, device: BackendV2) -> LocalSimulator:
        """The simulator of ``device``, with no noise yet (:meth:`cover` adds it)."""
        sim = cls.from_backend(device, noise_model=None, **LOCAL_SIMULATOR_OPTIONS)
        sim._noise_source = reported_device(device)
        sim._covered = frozenset()
        sim._used = {}
        return sim

    _noise_source: Device
    _covered: frozenset[int]
    _used: dict[int, tuple[QuantumCircuit, frozenset[int]]]

    def __deepcopy__(self, memo: dict) -> LocalSimulator:
        clone = copy.copy(self)
        clone._options = copy.copy(self._options)
        clone._options_configuration = dict(self._options_configuration)
        clone._options_properties = dict(self._options_properties)
        clone._configuration = copy.copy(self._configuration)
        memo[id(self)] = clone
        return clone

    @property
    def covered(self) -> frozenset[int]:
        """The qubits whose errors the noise model holds."""
        return self._covered

    def _qubits_of(self, circuit: QuantumCircuit) -> frozenset[int]:
        """The qubits ``circuit`` acts on (barriers aside), cached per circuit object."""
        hit = self._used.get(id(circuit))
        if hit is not None and hit[0] is circuit:
            return hit[1]
        used = frozenset(
            circuit.find_bit(q).index
            for inst in circuit.data
            if inst.operation.name != "barrier"
            for q in inst.qubits
        )
        self._used[id(circuit)] = (circuit, used)
        return used

    def cover(self, circuits: Sequence[QuantumCircuit]) -> None:
        """Make the noise model hold the errors of every qubit ``circuits`` act on."""
        need = self._covered.union(*(self._qubits_of(c) for c in circuits))
        if need != self._covered:
            nm = noise_model_from_device(self._noise_source, qubits=need)
            self.set_options(noise_model=nm)
            self._covered = need


def _account_file(options: IBMRuntimeOptions) -> Path:
    return Path(options.account_file) if options.account_file else DEFAULT_ACCOUNT_FILE


def _has_saved_account(options: IBMRuntimeOptions) -> bool:
    path = _account_file(options)
    if not path.is_file():
        return False
    try:
        accounts = loads_json(read_regular(path, 1 << 20, "IBM account file"), "IBM account file")
    except UserError:
        return False
    return isinstance(accounts, dict) and any(
        isinstance(a, dict) and a.get("channel", options.channel) == options.channel
        for a in accounts.values()
    )


class IBMRuntimeBackend(QuantumBackend):
    """IBM Quantum (or its local testing mode) behind the :class:`QuantumBackend` interface."""

    Options: ClassVar[type[IBMRuntimeOptions]] = IBMRuntimeOptions  # type: ignore[assignment]

    @classmethod
    def availability(cls, options: IBMRuntimeOptions) -> Availability:  # type: ignore[override]
        """Package importable, and either local testing mode or an account (no network use)."""
        if importlib.util.find_spec("qiskit_ibm_runtime") is None:
            return Availability(
                False,
                f"needs qiskit-ibm-runtime ({INSTALL_HINT}) and an IBM Quantum account "
                "(set QISKIT_IBM_TOKEN or save an account with "
                "QiskitRuntimeService.save_account)",
            )
        if options.local_fake_backend:
            return Availability(True)
        if os.environ.get("QISKIT_IBM_TOKEN") or _has_saved_account(options):
            return Availability(True)
        return Availability(False, f"no IBM Quantum account found: {ACCOUNT_HINT}")

    def __init__(self, profile, options: IBMRuntimeOptions) -> None:  # noqa: D107
        super().__init__(profile, options)
        self._mode_obj: Any = None
        self._journal = Path(options.journal) if options.journal else None
        if self._journal is not None:
            read_journal(self._journal)  # at set-up: a journal that is not ours is refused
        self.service = None
        self.local: LocalSimulator | None = None
        if options.local_fake_backend:
            self.device = _fake_device(options.local_fake_backend)
            self.local = LocalSimulator.for_device(self.device)
        else:
            self.service, self.device = self._connect(options)

    @staticmethod
    def _connect(options: IBMRuntimeOptions):
        from qiskit_ibm_runtime import QiskitRuntimeService  # optional [ibm] extra

        # optional [ibm] extra
        from qiskit_ibm_runtime.accounts.exceptions import AccountNotFoundError

        token = os.environ.get("QISKIT_IBM_TOKEN") or None
        kwargs: dict[str, Any] = {"channel": options.channel}
        if token:
            kwargs["token"] = token
        if options.instance:
            kwargs["instance"] = options.instance
        if options.account_file:
            kwargs["filename"] = options.account_file
        try:
            service = QiskitRuntimeService(**kwargs)
            device = (
                service.backend(options.backend_name)
                if options.backend_name
                else service.least_busy(operational=True, simulator=False)
            )
        except AccountNotFoundError:
            raise BackendUnavailable(f"no IBM Quantum account found: {ACCOUNT_HINT}") from None
        except Exception as err:  # the runtime raises many types; classify by cause
            if _is_network_failure(err):
                raise BackendUnavailable(
                    "cannot reach IBM Quantum (no network: the connection to the IBM Cloud "
                    "endpoint failed, so the account was not checked); connect to the internet "
                    "or set a proxy, or use local_fake_backend to test offline"
                ) from None
            msg = _redact(f"{type(err).__name__}: {err}", token)
            raise BackendUnavailable(
                f"IBM Quantum refused the request ({msg}); check QISKIT_IBM_TOKEN, the instance "
                "and backend_name"
            ) from None
        return service, device

    def _device_truth(self) -> HardwareTruth:
        """The device's Target as the runtime reports it; confusions from its measure errors."""
        return HardwareTruth.reported(self.device.target, None, str(self.device.name), ideal=False)

    # -- modes and journal ----------------------------------------------------------------

    def _mode(self):
        """What the primitives run on: the device (the local simulator offline), or its mode."""
        backend = self.device if self.local is None else self.local
        if self.options.mode == "job":
            return backend
        if self._mode_obj is None:
            from qiskit_ibm_runtime import Batch, Session  # optional [ibm] extra

            kind = Batch if self.options.mode == "batch" else Session
            self._mode_obj = kind(backend=backend)
        return self._mode_obj

    def call_timeout_s(self, floor_s: float, experiments: int | None = None) -> float:
        """The base class's scaled timeout in local mode; ``floor_s`` with an account.

        A real device's job time is mostly its queue, not this machine's load: that path keeps
        the configured timeout.
        """
        if self.local is None:
            return floor_s
        return super().call_timeout_s(floor_s, experiments)

    def close(self) -> None:
        """Close the Batch / Session, if one is open."""
        if self._mode_obj is not None:
            self._mode_obj.close()
            self._mode_obj = None

    def recorded_jobs(self) -> list[dict[str, Any]]:
        """The journal's entries (empty without a journal)."""
        return [] if self._journal is None else read_journal(self._journal)

    def _record(self, job, n_pubs: int, shots: Sequence[int]) -> None:
        if self._journal is None:
            return
        entry = {
            "job_id": job.job_id(),
            "backend": self.device.name,
            "mode": self.options.mode,
            "local": bool(self.options.local_fake_backend),
            "pubs": n_pubs,
            "shots": list(shots),
            "submitted_at": _dt.datetime.now(_dt.UTC).isoformat(),
        }
        old = "".join(json.dumps(e, sort_keys=True) + "\n" for e in read_journal(self._journal))
        text = old + json.dumps(entry, sort_keys=True) + "\n"
        write_atomic(self._journal, lambda p: p.write_text(text, encoding="utf-8"))

    # -- execution ------------------------------------------------------------------------

    def _run_counts(
        self, items: Sequence[tuple[QuantumCircuit, np.ndarray]], shots: Sequence[int]
    ) -> list[np.ndarray]:
        """Counts of each PUB; one job per shot count, as IBM's Sampler takes only one a job.

        PUBs of one count share a job (most calls: one job); the jobs run in the order their
        count first appears, and the counts come back in the PUBs' order.
        """
        out: dict[int, np.ndarray] = {}
        for count in dict.fromkeys(int(s) for s in shots):
            where = [i for i, s in enumerate(shots) if int(s) == count]
            job = self._run_job([items[i] for i in where], count)
            out.update(zip(where, job, strict=True))
        return [out[i] for i in range(len(items))]

    def _run_job(
        self, items: Sequence[tuple[QuantumCircuit, np.ndarray]], shots: int
    ) -> list[np.ndarray]:
        """One Sampler job of PUBs with the same shot count."""
        from qiskit_ibm_runtime.executor_sampler import Sampler  # optional [ibm] extra

        pubs = [(circ, vals if circ.num_parameters else None, shots) for circ, vals in items]
        sampler = Sampler(mode=self._mode())
        if self.local is not None:
            self.local.cover([circ for circ, _ in items])
            sampler.options.simulator.seed_simulator = self.next_seed()
        job = sampler.run(pubs)
        self._record(job, len(pubs), [shots] * len(pubs))  # before waiting: a crash keeps the id
        result = (
            job.result(timeout=self.options.result_timeout_s)
            if (self.options.result_timeout_s)
            else job.result()
        )
        return [
            _dense_counts(circ, pub_result.data, vals.shape[0] if circ.num_parameters else 1)
            for (circ, vals), pub_result in zip(items, result, strict=True)
        ]


def _dense_counts(circ: QuantumCircuit, data, batch: int) -> np.ndarray:
    """Counts ``[batch, 2^m]`` from a pub result's bit arrays (one per classical register)."""
    m = circ.num_clbits
    total = None
    for creg in circ.cregs:
        arr = np.asarray(getattr(data, creg.name).array)  # [*shape, shots, nbytes], big-endian
        nbytes = arr.shape[-1]
        ints = np.zeros(arr.shape[:-1], dtype=np.int64)
        for j in range(nbytes):
            ints |= arr[..., j].astype(np.int64) << (8 * (nbytes - 1 - j))
        offset = circ.find_bit(creg[0]).index
        ints = ints << offset
        total = ints if total is None else total | ints
    assert total is not None
    total = total.reshape(batch, -1)
    flat = total + (np.arange(batch)[:, None] << m)
    return np.bincount(flat.ravel(), minlength=batch << m).reshape(batch, 2**m)
