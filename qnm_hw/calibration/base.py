"""The calibration job interface: :class:`CalibrationJob` (settings, run, merge, summary).

A job is one class in one file, published under the entry-point group
``qnm_hw.calibration_jobs`` (``pyproject.toml``; :mod:`qnm_hw.calibration.registry`), so a
third-party package adds one the way it adds a backend. The runner
(:func:`qnm_hw.calibration.run_calibration`) drives every job the same way::

    result = job.run(backend, settings, record, context)   # measure
    record = job.merge(record, result)                     # what it measured, into the record
    record = record.with_job(job.name, entry)              # its settings, raw data, results
    job.summary(result), job.table(result)                 # what the command line prints

``settings`` is the job's own :class:`~qnm_hw.core.config.Section` model (``Settings``),
validated when the job file is read; ``record`` is the typed record being written
(:mod:`qnm_hw.hardware.record_schema`), so a merge is typed and validated, not a string-key
edit of a dict.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Literal, Protocol

import numpy as np
import pydantic

from qnm_hw.core.config import Section
from qnm_hw.core.errors import ConfigError
from qnm_hw.hardware.neuromorphic.spec import NetworkSpec

if TYPE_CHECKING:
    from qnm_hw.core.registry import Backend
    from qnm_hw.hardware.record_schema import Record


class Results(pydantic.BaseModel):
    """Base of a job's typed results (what its entry's ``results`` holds)."""

    model_config = pydantic.ConfigDict(extra="forbid", frozen=True)


@dataclass(frozen=True)
class JobResult:
    """What one run of a job measured.

    Attributes:
        settings: The settings as run (as given, plus what the job resolved: the record keeps
            them).
        raw: The raw data (counts, survival curves, a grid...), kept in the record as it is.
        results: The job's typed results.
    """

    settings: dict[str, Any]
    raw: Any
    results: Results

    def results_json(self) -> dict[str, Any]:
        """The results as the record's entry holds them."""
        return self.results.model_dump(mode="json")


@dataclass(frozen=True)
class JobTable:
    """A table a job's result adds to the command line's output (rendered by the CLI).

    Attributes:
        title: The table's title.
        columns: Column headers.
        rows: One list of cells per row, as text.
        bold: ``(row, column)`` cells to emphasise (e.g. the lowest RMSE).
    """

    title: str
    columns: list[str]
    rows: list[list[str]]
    bold: set[tuple[int, int]] = field(default_factory=set)


class Workload(Protocol):
    """Where a neuromorphic job's network and inputs come from when the caller gives none.

    Calibration knows nothing of the forest or the agent; the default workload (prior rollouts
    and the run's untrained network, :class:`qnm_hw.hybrid.workload.PriorRollouts`) is handed in.
    """

    def network(self, settings: dict[str, Any]) -> NetworkSpec:
        """The network to calibrate for, from the job's ``network`` settings."""
        ...

    def inputs(self, settings: dict[str, Any]) -> np.ndarray:
        """Recorded network inputs, from the job's ``observations`` settings."""
        ...


class JobContext:
    """What a calibration run hands every job besides the backend: the network and its inputs.

    The network and inputs are made once per run, from the first job that asks (its
    ``network`` / ``observations`` settings as given), and shared with the jobs after it.
    """

    def __init__(self, network: NetworkSpec | None, inputs: Any, workload: Workload | None) -> None:
        self._network, self._inputs, self._workload = network, inputs, workload
        self._made: tuple[NetworkSpec, np.ndarray] | None = None

    def network_and_inputs(self, given: dict[str, Any]) -> tuple[NetworkSpec, np.ndarray]:
        """The network to calibrate for and recorded inputs ``[rows, n_in]`` (made once).

        Raises:
            ConfigError: neither given nor a workload to make them, or shapes that disagree.
        """
        if self._made is None:
            self._made = self._make(given)
        return self._made

    def _make(self, given: dict[str, Any]) -> tuple[NetworkSpec, np.ndarray]:
        network, inputs, workload = self._network, self._inputs, self._workload
        if (network is None or inputs is None) and workload is None:
            raise ConfigError(
                "a neuromorphic calibration job needs a network and its inputs: pass network= "
                "and inputs=, or a workload= that makes them (qnm_hw.hybrid.workload."
                "PriorRollouts)"
            )
        spec = network if network is not None else workload.network(given.get("network", {}))
        x = inputs if inputs is not None else workload.inputs(given.get("observations", {}))
        x = np.asarray(x, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != spec.n_in:
            raise ConfigError(
                f"recorded inputs have shape {list(x.shape)} but the network takes "
                f"{spec.n_in} inputs"
            )
        return spec, x


class CalibrationJob(abc.ABC):
    """One calibration job: its settings model, how it runs, merges and summarises.

    Subclasses set the class attributes and implement :meth:`run`, :meth:`merge` and
    :meth:`summary`; the registry checks an entry point names a subclass.

    Attributes:
        name: The ``--job`` name (and the key of its entry in a record's ``jobs``).
        kind: ``quantum`` or ``neuromorphic``: the backends it calibrates.
        description: One line for the job list.
        order: Position in ``--job all`` (lower first; a job reading what another measured
            comes after it: mitigation after readout, timing after quantization).
        Settings: Its settings model (``[settings]`` of a job file).
        default_settings: Settings used when no shipped job file names it (a plugin's).
    """

    name: ClassVar[str]
    kind: ClassVar[Literal["quantum", "neuromorphic"]]
    description: ClassVar[str] = ""
    order: ClassVar[int] = 100
    Settings: ClassVar[type[Section]]
    default_settings: ClassVar[dict[str, Any]] = {}

    def applies_to(self, backend: Backend) -> str | None:
        """Why this job does not apply to ``backend`` (None: it does; ``all`` skips it if not)."""
        return None

    def check(self, settings: Any) -> None:  # noqa: B027
        """What the settings model cannot say (raises ConfigError); nothing by default."""

    @abc.abstractmethod
    def run(
        self, backend: Backend, settings: Any, record: Record, context: JobContext
    ) -> JobResult:
        """Measure on ``backend`` (bare: without a record) with validated ``settings``.

        ``record`` is the record so far (the device as reported, and what earlier jobs of this
        run or of the record being extended measured).
        """

    @abc.abstractmethod
    def merge(self, record: Record, result: JobResult) -> Record:
        """The record with what ``result`` measured (a new, validated record)."""

    @abc.abstractmethod
    def summary(self, result: JobResult) -> str:
        """One line for the command line: what it found."""

    def table(self, result: JobResult) -> JobTable | None:
        """A table of the result for the command line, if the job has one."""
        return None
