"""The calibration runner: :func:`run_calibration` runs jobs on a backend and writes its record.

Jobs come from the registry (:mod:`qnm_hw.calibration.registry`), each one file implementing
:class:`~qnm_hw.calibration.base.CalibrationJob`. A quantum record starts from what the device
*reports* (Target errors, durations, T1/T2) and each job replaces what it measured (``sources``
says which is which); a neuromorphic record starts empty. Everything that can be checked is
checked before a circuit runs: the profile, its kind and availability, the job names and
settings, the output record. The record is written once, atomically, after the last job.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from qnm_hw.calibration.base import CalibrationJob, JobContext, JobResult, Workload
from qnm_hw.calibration.registry import JobDefinition, job_list
from qnm_hw.core.atomic import check_output_path
from qnm_hw.core.errors import BackendUnavailable, ConfigError, FileFormatError
from qnm_hw.core.provenance import library_versions, utc_now
from qnm_hw.core.registry import Backend, load_profile, resolve
from qnm_hw.hardware import records
from qnm_hw.hardware.neuromorphic import NeuromorphicBackend
from qnm_hw.hardware.quantum import QuantumBackend, load_backend
from qnm_hw.hardware.record_schema import JobEntry, Record
from qnm_hw.hardware.records import user_record_path

__all__ = ["CalibrationRun", "Workload", "default_record_path", "run_calibration"]


@dataclass(frozen=True)
class CalibrationRun:
    """What :func:`run_calibration` did.

    Attributes:
        path: The record written.
        record: The record (typed, validated).
        ran: Each job run, with its result (in the order they ran).
        next_runs_use_it: It is the user's record of the profile and the backend takes
            records: the next run on the profile uses it
            (:func:`~qnm_hw.hardware.records.choose_record`).
    """

    path: Path
    record: Record
    ran: list[tuple[CalibrationJob, JobResult]]
    next_runs_use_it: bool = False


def _bare_backend(name: str, kind: str) -> Backend:
    """The profile's backend *without* its calibration record (it is what is being measured)."""
    profile = load_profile(name)
    if profile.kind != kind:
        flag = "--quantum" if profile.kind == "quantum" else "--neuro"
        raise ConfigError(f"backend {profile.name!r} is a {profile.kind} backend: use {flag}")
    if kind == "quantum":
        return load_backend(name, use_profile_calibration=False)
    cls, options = resolve(profile)
    avail = cls.availability(options)
    if not avail.ok:
        raise BackendUnavailable(f"{profile.name}: {avail.reason}")
    return cls(profile, options)  # built directly: no record applied


def default_record_path(backend: Backend) -> Path:
    """Where a backend's record goes without ``--out``: ``user_records_dir()/<name>.json``.

    It is the record the next run on that profile uses (:func:`~qnm_hw.hardware.records.
    choose_record`), unless the run names another.
    """
    return user_record_path(backend.name)


def _start_record(backend: Backend, out: Path, fresh: bool, force: bool) -> Record:
    if out.exists() and not fresh:
        try:
            rec = records.load_record(out, backend, force=False)
            return rec.merged(created=utc_now(), versions=library_versions())
        except (ConfigError, FileFormatError) as err:
            if not force:
                raise ConfigError(
                    f"{out} holds a record this job cannot extend ({err}); pass --force to "
                    "replace it, run --job all, or choose another --out"
                ) from None
    return records.new_record(backend)


def _applicable(specs: list[JobDefinition], backend: Backend, every: bool) -> list[JobDefinition]:
    """``--job all``: the jobs that apply; a job named: refused if it does not apply."""
    out = []
    for s in specs:
        why = s.job.applies_to(backend)
        if why is None:
            out.append(s)
        elif not every:
            raise ConfigError(f"{why}; choose another --job (--job all runs the ones that apply)")
    return out


def run_calibration(
    backend_name: str,
    kind: str,
    job: str = "all",
    out: str | Path | None = None,
    *,
    force: bool = False,
    network: Any = None,
    inputs: Any = None,
    workload: Workload | None = None,
    progress: Callable[[str, int, int, dict[str, Any]], None] | None = None,
) -> CalibrationRun:
    """Run calibration job(s) on a backend profile and write its record atomically.

    Args:
        backend_name: Profile name or path.
        kind: ``quantum`` or ``neuromorphic``.
        job: A job name, a job TOML path, or ``all`` (every job of the kind that applies to
            the backend: :meth:`~qnm_hw.calibration.base.CalibrationJob.applies_to`).
        out: Record path (default: ``user_records_dir()/<name>.json``, the record the next
            run on the profile uses; never the package).
        force: Replace an existing record this run cannot extend (stale or corrupt).
        network: Neuromorphic jobs: the :class:`NetworkSpec` to calibrate for (default: from
            ``workload``).
        inputs: Neuromorphic jobs: recorded network inputs (default: from ``workload``).
        workload: Neuromorphic jobs: makes the network and inputs not given (the command line
            passes :class:`qnm_hw.hybrid.workload.PriorRollouts`).
        progress: ``(phase, jobs done, jobs, {"job": name of the next job})`` before the first
            job and after each (:data:`qnm_hw.runs.driver.ProgressFn`'s shape).

    Returns:
        The record's path, the record, and each job's result.
    """
    specs = job_list(kind, job)
    backend = _bare_backend(backend_name, kind)
    try:
        specs = _applicable(specs, backend, job == "all")
        path = Path(out) if out is not None else default_record_path(backend)
        check_output_path(path, folder=False, what="record file", example=f"{backend.name}.json")
        rec = _start_record(backend, path, job == "all", force)
        context = JobContext(network, inputs, workload)
        ran = []
        if progress is not None and specs:
            progress("calibration jobs", 0, len(specs), {"job": specs[0].name})
        for done, s in enumerate(specs, start=1):
            result = s.job.run(backend, s.settings, rec, context)
            entry = JobEntry(
                created=utc_now(),
                source=s.source,
                settings=result.settings,
                raw=result.raw,
                results=result.results_json(),
            )
            rec = s.job.merge(rec, result).with_job(s.name, entry)
            ran.append((s.job, result))
            if progress is not None:
                following = specs[done].name if done < len(specs) else None
                progress("calibration jobs", done, len(specs), {"job": following})
        records.write_record(path, rec)
    finally:
        if isinstance(backend, QuantumBackend):
            backend.close()
    takes = isinstance(backend, QuantumBackend) or (
        isinstance(backend, NeuromorphicBackend) and backend.takes_records
    )
    mine = path.resolve() == default_record_path(backend).resolve()
    return CalibrationRun(path, rec, ran, next_runs_use_it=mine and takes)
