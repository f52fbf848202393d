"""The calibration jobs registry and the job definitions (``calibration/jobs/*.toml``).

Jobs are :class:`~qnm_hw.calibration.base.CalibrationJob` subclasses published under the
entry-point group ``qnm_hw.calibration_jobs`` (``pyproject.toml``), like backends and
algorithms: a third-party package adds a job by declaring its own entry point, and it appears in
``qnm-hw calibrate --job``. :func:`register_job` adds one in this process (tests, notebooks).

A job *definition* is its settings: a shipped job file names the job and its settings::

    name = "readout"
    kind = "quantum"
    description = "prepare-and-measure confusion matrices"
    [settings]
    shots = 4000

``--job NAME`` reads the shipped file of that name (a job without one: its
``default_settings``); ``--job FILE.toml`` a user's. ``[settings]`` is checked against the
job's own model on load, so a bad setting is refused before any circuit runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from importlib import metadata, resources
from pathlib import Path
from typing import Any

from qnm_hw.calibration.base import CalibrationJob
from qnm_hw.core.atomic import read_text_regular
from qnm_hw.core.config import Section
from qnm_hw.core.errors import BackendUnavailable, ConfigError
from qnm_hw.core.parsing import loads_toml
from qnm_hw.core.registry import load_entry_point, validate_model

ENTRY_POINT_GROUP = "qnm_hw.calibration_jobs"
MAX_JOB_BYTES = 1 << 20
_JOB_KEYS = {"name", "kind", "description", "settings"}
#: Jobs registered in this process (:func:`register_job`).
_LOCAL_JOBS: dict[str, type[CalibrationJob]] = {}


@dataclass(frozen=True)
class JobDefinition:
    """A job and the settings to run it with.

    Attributes:
        job: The job.
        settings: Its validated settings model.
        given: The settings as the file gave them (the record keeps these, not the defaults).
        source: Where they came from: ``shipped:NAME.toml``, a user's file path, or the
            job's defaults.
    """

    job: CalibrationJob
    settings: Section
    given: dict[str, Any]
    source: str

    @property
    def name(self) -> str:
        """The job's name."""
        return self.job.name


@cache
def _entry_points() -> dict[str, metadata.EntryPoint]:
    eps = {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}
    if not eps and not _LOCAL_JOBS:
        raise BackendUnavailable(
            "no calibration jobs are registered: install the package (`make install` or "
            "`pip install -e .`) so its entry points exist"
        )
    return eps


def job_names() -> list[str]:
    """Every registered job name (entry points and in-process), without importing them."""
    return sorted(set(_entry_points()) | set(_LOCAL_JOBS))


@cache
def job_class(name: str) -> type[CalibrationJob]:
    """The job class registered as ``name``.

    Raises:
        ConfigError: no such job.
        BackendUnavailable: its module fails to import, or it is not a CalibrationJob.
    """
    if name in _LOCAL_JOBS:
        return _LOCAL_JOBS[name]
    eps = _entry_points()
    if name not in eps:
        raise ConfigError(f"unknown calibration job {name!r}; known: {', '.join(job_names())}, all")
    cls = load_entry_point(eps[name], f"calibration job {name!r}")
    if not (isinstance(cls, type) and issubclass(cls, CalibrationJob)) or cls.name != name:
        raise BackendUnavailable(
            f"entry point {name} = {eps[name].value} is not a CalibrationJob named {name!r}"
        )
    return cls


def register_job(cls: type[CalibrationJob]) -> None:
    """Make ``cls`` the job ``cls.name`` in this process, as an entry point would.

    Raises:
        ConfigError: not a CalibrationJob, or its name is another job's.
    """
    if not (isinstance(cls, type) and issubclass(cls, CalibrationJob)):
        raise ConfigError(f"a calibration job must be a CalibrationJob subclass, got {cls!r}")
    taken = cls.name in _entry_points() or _LOCAL_JOBS.get(cls.name, cls) is not cls
    if taken:
        raise ConfigError(f"calibration job name {cls.name!r} is taken; choose another name")
    _LOCAL_JOBS[cls.name] = cls
    job_class.cache_clear()


def jobs_of(kind: str) -> list[type[CalibrationJob]]:
    """The registered jobs of ``kind``, in ``--job all`` order (:attr:`CalibrationJob.order`)."""
    jobs = [job_class(n) for n in job_names()]
    return sorted((j for j in jobs if j.kind == kind), key=lambda j: (j.order, j.name))


def jobs_dir() -> Path:
    """The shipped job definitions."""
    return Path(str(resources.files("qnm_hw") / "calibration_data" / "jobs"))


def _source_name(path: Path) -> str:
    """Where a job came from: ``shipped:NAME.toml`` for the package's own job files.

    A shipped record then names no folder of the machine that measured it; a user's job file
    is named by the path given.
    """
    if path.resolve().parent == jobs_dir().resolve():
        return f"shipped:{path.name}"
    return str(path)


def _definition(cls: type[CalibrationJob], given: Any, where: str, source: str) -> JobDefinition:
    if not isinstance(given, dict):
        raise ConfigError(f"{where}: [settings] must be a table")
    settings = validate_model(cls.Settings, given, f"{where}: settings")
    job = cls()
    try:
        job.check(settings)
    except ConfigError as err:
        raise ConfigError(f"{where}: {err}") from None
    # What the file set: the job's own defaults apply to the rest, and the record keeps the
    # settings as given.
    return JobDefinition(job, settings, settings.model_dump(exclude_unset=True), source)


def load_job(name_or_path: str) -> JobDefinition:
    """A job definition by name (shipped file, else the job's defaults) or a TOML file path."""
    if not (name_or_path.endswith(".toml") or "/" in name_or_path):
        cls = job_class(name_or_path)
        shipped = jobs_dir() / f"{name_or_path}.toml"
        if not shipped.is_file():
            where = f"calibration job {cls.name} (its defaults)"
            return _definition(cls, dict(cls.default_settings), where, f"defaults:{cls.name}")
        return _read_job_file(shipped)
    return _read_job_file(Path(name_or_path))


def _read_job_file(p: Path) -> JobDefinition:
    text = read_text_regular(p, MAX_JOB_BYTES, "calibration job file", ConfigError)
    data = loads_toml(text, f"calibration job {p}", ConfigError)
    bad = set(data) - _JOB_KEYS
    if bad:
        raise ConfigError(f"calibration job {p}: unknown keys {sorted(bad)}; allowed {_JOB_KEYS}")
    if data.get("name") not in job_names():
        raise ConfigError(f"calibration job {p}: name must be one of {job_names()}")
    cls = job_class(data["name"])
    if data.get("kind", cls.kind) != cls.kind:
        raise ConfigError(f"calibration job {p}: job {cls.name} is a {cls.kind} job")
    return _definition(cls, data.get("settings", {}), f"calibration job {p}", _source_name(p))


def job_list(kind: str, job: str) -> list[JobDefinition]:
    """The job definitions ``--job`` names (``all``: every job of the kind, in order)."""
    if job == "all":
        return [load_job(cls.name) for cls in jobs_of(kind)]
    spec = load_job(job)
    if spec.job.kind != kind:
        flag = "--quantum" if spec.job.kind == "quantum" else "--neuro"
        raise ConfigError(f"calibration job {spec.name} is a {spec.job.kind} job: use {flag}")
    return [spec]
