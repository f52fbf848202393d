"""Calibration job definitions (``calibration/jobs/*.toml``) and the job runner.

A job file names the job, its kind and its settings::

    name = "readout"
    kind = "quantum"
    description = "prepare-and-measure confusion matrices"
    [settings]
    shots = 4000

:func:`run_calibration` runs one job or all of a kind on a backend profile and merges the
results into the backend's record: the device description of a quantum record starts from what
the device *reports* (Target errors, durations, T1/T2) and each job replaces what it measured
(``sources`` says which is which). Everything that can be checked is checked before a circuit
runs: the profile, its kind and availability, the job names and settings, the output record.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal, Protocol

import numpy as np
from pydantic import Field

from qnm_hw.calibration import neuro_jobs, quantum_jobs
from qnm_hw.core.atomic import check_output_path, read_text_regular
from qnm_hw.core.config import Section
from qnm_hw.core.errors import BackendUnavailable, ConfigError, FileFormatError, ValidationError
from qnm_hw.core.parsing import loads_toml
from qnm_hw.core.provenance import library_versions, utc_now
from qnm_hw.core.registry import load_profile, resolve, validate_model
from qnm_hw.hardware import records
from qnm_hw.hardware.neuromorphic.spec import NetworkSpec
from qnm_hw.hardware.quantum import QuantumBackend, load_backend
from qnm_hw.hardware.quantum.truth import measured_readout_qubits

QUANTUM_JOBS = ("readout", "gates", "mitigation")
NEURO_JOBS = ("quantization", "timing")
MAX_JOB_BYTES = 1 << 20
_JOB_KEYS = {"name", "kind", "description", "settings"}


# Strict: a TOML true is not a count (pydantic would read it as 1).
Count = Annotated[int, Field(ge=1, le=10_000_000, strict=True)]
NonNegInt = Annotated[int, Field(ge=0, le=10_000_000, strict=True)]
Factor = Annotated[float, Field(gt=0.0, le=1e6)]


class ReadoutSettings(Section):
    """``readout``: prepare-and-measure shots, the qubits in use, and correlated qubit sets.

    ``qubits`` (default: all of a device up to 16 qubits, else the ``width`` the noise-adaptive
    layout picks for a line; :func:`~qnm_hw.calibration.quantum_jobs.qubits_in_use`).
    """

    shots: Count
    correlated_qubits: list[list[NonNegInt]] = []
    qubits: list[NonNegInt] | None = None
    width: Count = 6


class GatesSettings(Section):
    """``gates``: echo-decay sequence lengths (a decay fit needs at least three)."""

    shots: Count
    single_qubit_lengths: Annotated[list[NonNegInt], Field(min_length=3)]
    two_qubit_lengths: Annotated[list[NonNegInt], Field(min_length=3)]
    qubits: list[NonNegInt] | None = None
    width: Count = 6


class ZNESettings(Section):
    """The ZNE every ZNE strategy of the mitigation job uses (:class:`ZNE`'s arguments)."""

    scale_factors: list[Annotated[float, Field(ge=1.0, le=100.0)]] = [1.0, 3.0, 5.0]
    extrapolation: Literal["auto"] | Annotated[int, Field(ge=1, le=10, strict=True)] = "auto"
    allocation: Literal["weighted", "equal"] = "weighted"
    fold: Literal["gates_at_random", "global"] = "gates_at_random"


class MitigationSettings(Section):
    """``mitigation``: the known-answer circuits and the shot budgets compared."""

    shot_budgets: list[Count] | None = None  # empty or unset: the profile's shots
    repetitions: Count = 8
    ghz_sizes: list[Count] = [4]
    ghz_phases: list[float] = [0.0]
    qaoa_qubits: Count = 4
    qaoa_instances: Count = 1
    seed: NonNegInt = 0
    zne: ZNESettings = ZNESettings()
    strategies: list[Literal["raw", "readout", "m3", "zne", "readout+zne", "m3+zne"]] | None = None


class NetworkSettings(Section):
    """Overrides of the network a neuromorphic job calibrates for when no policy is given.

    That network is the workload's (the command line: the untrained network of the run
    config given by ``--preset``/``--config``/``--seed``); a field left out keeps its value.
    """

    n_hidden: Count | None = None
    steps: Count | None = None
    seed: NonNegInt | None = None


class ObservationSettings(Section):
    """The recorded observations of a neuromorphic job (prior rollouts)."""

    size: Annotated[
        list[Annotated[int, Field(ge=4, le=512)]], Field(min_length=3, max_length=3)
    ] = [
        20,
        20,
        6,
    ]
    n_agents: Count = 4
    max_cycles: Count = 50
    episodes: Count = 1
    seed: NonNegInt = 0
    max_rows: Count = 400


class QuantizationSettings(Section):
    """``quantization``: the grid of per-layer scale factors and the reference simulator."""

    reference: str = "nengo-cpu"
    batch: Count = 50
    hidden_factors: Annotated[list[Factor], Field(min_length=1)] = [0.5, 0.75, 1.0, 1.5, 2.0]
    guard_factors: Annotated[list[Factor], Field(min_length=1)] = [0.5, 1.0, 2.0]
    network: NetworkSettings = NetworkSettings()
    observations: ObservationSettings = ObservationSettings()


class TimingSettings(Section):
    """``timing``: decisions timed, agents per decision."""

    n_agents: Count = 4
    decisions: Count = 50
    network: NetworkSettings = NetworkSettings()
    observations: ObservationSettings = ObservationSettings()


#: Each job's settings model: ``[settings]`` of a job file is checked against it on load.
SETTINGS: dict[str, type[Section]] = {
    "readout": ReadoutSettings,
    "gates": GatesSettings,
    "mitigation": MitigationSettings,
    "quantization": QuantizationSettings,
    "timing": TimingSettings,
}


def jobs_dir() -> Path:
    """The shipped job definitions."""
    return Path(str(resources.files("qnm_hw") / "calibration_data" / "jobs"))


def load_job(name_or_path: str) -> dict[str, Any]:
    """A job definition by name (shipped) or path to a TOML file, shape-checked."""
    p = Path(name_or_path)
    if not (name_or_path.endswith(".toml") or "/" in name_or_path):
        p = jobs_dir() / f"{name_or_path}.toml"
        if not p.is_file():
            known = ", ".join(sorted(x.stem for x in jobs_dir().glob("*.toml")))
            raise ConfigError(f"unknown calibration job {name_or_path!r}; known: {known}, all")
    text = read_text_regular(p, MAX_JOB_BYTES, "calibration job file", ConfigError)
    data = loads_toml(text, f"calibration job {p}", ConfigError)
    bad = set(data) - _JOB_KEYS
    if bad:
        raise ConfigError(f"calibration job {p}: unknown keys {sorted(bad)}; allowed {_JOB_KEYS}")
    if data.get("name") not in QUANTUM_JOBS + NEURO_JOBS:
        raise ConfigError(f"calibration job {p}: name must be one of {QUANTUM_JOBS + NEURO_JOBS}")
    kind = "quantum" if data["name"] in QUANTUM_JOBS else "neuromorphic"
    if data.get("kind", kind) != kind:
        raise ConfigError(f"calibration job {p}: job {data['name']} is a {kind} job")
    if not isinstance(data.get("settings", {}), dict):
        raise ConfigError(f"calibration job {p}: [settings] must be a table")
    checked = validate_model(
        SETTINGS[data["name"]], data.get("settings", {}), f"calibration job {p}: settings"
    )
    if data["name"] == "mitigation":
        try:  # what the model cannot say: the ZNE's own consistency (distinct factors...)
            quantum_jobs.job_strategies(checked.model_dump(exclude_unset=True))
        except ValidationError as err:
            raise ConfigError(f"calibration job {p}: {err}") from None
    return {
        "name": data["name"],
        "kind": kind,
        # What the file set (the jobs' own defaults apply to the rest, and the record keeps
        # the settings as given).
        "settings": checked.model_dump(exclude_unset=True),
        "source": _source_name(p),
    }


def _source_name(path: Path) -> str:
    """Where a job came from: ``shipped:NAME.toml`` for the package's own job files.

    A shipped record then names no folder of the machine that measured it; a user's job file
    is named by the path given.
    """
    if path.resolve().parent == jobs_dir().resolve():
        return f"shipped:{path.name}"
    return str(path)


def job_list(kind: str, job: str) -> list[dict[str, Any]]:
    """The job definitions ``--job`` names (``all``: every job of the kind, in order)."""
    names = QUANTUM_JOBS if kind == "quantum" else NEURO_JOBS
    if job == "all":
        return [load_job(n) for n in names]
    spec = load_job(job)
    if spec["kind"] != kind:
        flag = "--quantum" if spec["kind"] == "quantum" else "--neuro"
        raise ConfigError(f"calibration job {spec['name']} is a {spec['kind']} job: use {flag}")
    return [spec]


def _bare_backend(name: str, kind: str):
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
    if "calibration" in type(options).model_fields:
        options = options.model_copy(update={"calibration": None})
    return cls(profile, options)


def user_records_dir() -> Path:
    """Where records go without ``--out``: the XDG data folder, never the package.

    ``$XDG_DATA_HOME/qnm-hw/calibration`` (default ``~/.local/share/qnm-hw/calibration``), as
    the XDG Base Directory specification puts user data; the shipped records stay read-only.
    """
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "qnm-hw" / "calibration"


def default_record_path(backend) -> Path:
    """Where a backend's record goes without ``--out``: ``user_records_dir()/<name>.json``."""
    return user_records_dir() / f"{backend.name}.json"


def _start_record(backend, out: Path, jobs: list[str], fresh: bool, force: bool) -> dict:
    if out.exists() and not fresh:
        try:
            rec = records.load_record(out, backend, force=False)
            rec = dict(rec)
            rec["created"] = utc_now()
            rec["versions"] = library_versions()
            return rec
        except (ConfigError, FileFormatError) as err:
            if not force:
                raise ConfigError(
                    f"{out} holds a record this job cannot extend ({err}); pass --force to "
                    "replace it, run --job all, or choose another --out"
                ) from None
    rec = records.new_record(backend)
    if isinstance(backend, QuantumBackend):
        rec.update(backend.device_truth.record_fields())
        rec["sources"] = {
            "readout_confusion": "reported",
            "gate_errors": "reported",
            "gate_durations": "reported",
            "t1": "reported",
            "t2": "reported",
        }
    return rec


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


def _spec_and_inputs(
    settings: dict[str, Any], network: Any, inputs: Any, workload: Workload | None
) -> tuple[NetworkSpec, np.ndarray]:
    if (network is None or inputs is None) and workload is None:
        raise ConfigError(
            "a neuromorphic calibration job needs a network and its inputs: pass network= and "
            "inputs=, or a workload= that makes them (qnm_hw.hybrid.workload.PriorRollouts)"
        )
    spec = network if network is not None else workload.network(settings.get("network", {}))
    x = inputs if inputs is not None else workload.inputs(settings.get("observations", {}))
    x = np.asarray(x, dtype=np.float32)
    if x.ndim != 2 or x.shape[1] != spec.n_in:
        raise ConfigError(
            f"recorded inputs have shape {list(x.shape)} but the network takes {spec.n_in} inputs"
        )
    return spec, x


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
) -> tuple[Path, dict[str, Any]]:
    """Run calibration job(s) on a backend profile and write its record atomically.

    Args:
        backend_name: Profile name or path.
        kind: ``quantum`` or ``neuromorphic``.
        job: A job name, a job TOML path, or ``all`` (every job of the kind that applies to
            the backend: :func:`~qnm_hw.calibration.neuro_jobs.not_applicable`).
        out: Record path (default: ``user_records_dir()/<name>.json``; never the package).
        force: Replace an existing record this run cannot extend (stale or corrupt).
        network: Neuromorphic jobs: the :class:`NetworkSpec` to calibrate for (default: from
            ``workload``).
        inputs: Neuromorphic jobs: recorded network inputs (default: from ``workload``).
        workload: Neuromorphic jobs: makes the network and inputs not given (the command line
            passes :class:`qnm_hw.hybrid.workload.PriorRollouts`).
        progress: ``(phase, jobs done, jobs, {"job": name of the next job})`` before the first
            job and after each (:data:`qnm_hw.runs.driver.ProgressFn`'s shape).

    Returns:
        The record's path and the record.
    """
    specs = job_list(kind, job)
    backend = _bare_backend(backend_name, kind)
    if job == "all":  # every job that applies to this backend (quantization: Loihi only)
        specs = [s for s in specs if neuro_jobs.not_applicable(s["name"], backend) is None]
    try:
        path = Path(out) if out is not None else default_record_path(backend)
        check_output_path(path, folder=False, what="record file", example=f"{backend.name}.json")
        rec = _start_record(backend, path, [s["name"] for s in specs], job == "all", force)
        spec_x = None
        if progress is not None:
            progress("calibration jobs", 0, len(specs), {"job": specs[0]["name"]})
        for done, s in enumerate(specs, start=1):
            if s["name"] in QUANTUM_JOBS:
                res = _run_quantum_job(backend, s, rec)
            else:
                if spec_x is None:
                    spec_x = _spec_and_inputs(s["settings"], network, inputs, workload)
                if s["name"] == "quantization":
                    res = neuro_jobs.quantization_job(backend, s["settings"], *spec_x)
                    rec["scale_factors"] = res["results"]["scale_factors"]
                else:
                    res = neuro_jobs.timing_job(_with_factors(backend, rec), s["settings"], *spec_x)
            rec["jobs"][s["name"]] = {"created": utc_now(), "source": s["source"], **res}
            if progress is not None:
                following = specs[done]["name"] if done < len(specs) else None
                progress("calibration jobs", done, len(specs), {"job": following})
        records.write_record(path, rec)
    finally:
        if isinstance(backend, QuantumBackend):
            backend.close()
    return path, rec


def _run_quantum_job(backend: QuantumBackend, spec: dict[str, Any], rec: dict[str, Any]):
    """Run one quantum job and merge what it measured into the record."""
    if spec["name"] == "readout":
        res = quantum_jobs.readout_job(backend, spec["settings"])
        measured = res["results"]["qubits"]
        for q, m in zip(measured, res["results"]["readout_confusion"], strict=True):
            rec["readout_confusion"][q] = m
        rec["readout_qubits"] = sorted(set(measured_readout_qubits(rec)) | set(measured))
        rec["correlated_readout"] = res["results"]["correlated_readout"]
        rec["sources"]["readout_confusion"] = "measured"
    elif spec["name"] == "gates":
        res = quantum_jobs.gates_job(backend, spec["settings"])
        for name, table in res["results"]["gate_errors"].items():
            old = rec["gate_errors"].get(name)
            if isinstance(table, list) and isinstance(old, list):
                for q, e in zip(res["results"]["qubits"], table, strict=True):
                    old[q] = e
            elif isinstance(table, dict) and isinstance(old, dict):
                old.update(table)
            else:
                rec["gate_errors"][name] = table
        rec["sources"]["gate_errors"] = "measured"
    else:
        # Mitigate with what was measured, as the policy runtime will.
        backend.apply_record(records.validate_record(dict(rec)))
        res = quantum_jobs.mitigation_job(backend, spec["settings"])
    return res


def _with_factors(backend, rec: dict[str, Any]):
    """The backend with the record's scale factors (timing measures the calibrated mapping)."""
    if "scale_factors" not in type(backend.options).model_fields or not rec.get("scale_factors"):
        return backend
    opts = backend.options.model_copy(update={"scale_factors": rec["scale_factors"]})
    return type(backend)(backend.profile, opts)
