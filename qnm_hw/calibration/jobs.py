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

import tomllib
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Protocol

import numpy as np
from pydantic import Field

from qnm_hw.calibration import neuro_jobs
from qnm_hw.calibration.quantum_jobs import gates_job, mitigation_job, readout_job
from qnm_hw.core.config import Section
from qnm_hw.core.errors import BackendUnavailable, ConfigError, FileFormatError
from qnm_hw.core.provenance import library_versions, utc_now
from qnm_hw.core.registry import load_profile, resolve, validate_model
from qnm_hw.hardware import records
from qnm_hw.hardware.neuromorphic.spec import NetworkSpec
from qnm_hw.hardware.quantum.targets import two_qubit_gate

QUANTUM_JOBS = ("readout", "gates", "mitigation")
NEURO_JOBS = ("quantization", "timing")
_JOB_KEYS = {"name", "kind", "description", "settings"}


# Strict: a TOML true is not a count (pydantic would read it as 1).
Count = Annotated[int, Field(ge=1, le=10_000_000, strict=True)]
NonNegInt = Annotated[int, Field(ge=0, le=10_000_000, strict=True)]
Factor = Annotated[float, Field(gt=0.0, le=1e6)]


class ReadoutSettings(Section):
    """``readout``: prepare-and-measure shots, and the qubit sets for correlated matrices."""

    shots: Count
    correlated_qubits: list[list[NonNegInt]] = []


class GatesSettings(Section):
    """``gates``: echo-decay sequence lengths (a decay fit needs at least three)."""

    shots: Count
    single_qubit_lengths: Annotated[list[NonNegInt], Field(min_length=3)]
    two_qubit_lengths: Annotated[list[NonNegInt], Field(min_length=3)]


class MitigationSettings(Section):
    """``mitigation``: the known-answer circuits and the shot budgets compared."""

    shot_budgets: list[Count] | None = None  # empty or unset: the profile's shots
    repetitions: Count = 8
    ghz_sizes: list[Count] = [4]
    ghz_phases: list[float] = [0.0]
    qaoa_qubits: Count = 4
    qaoa_instances: Count = 1
    seed: NonNegInt = 0


class NetworkSettings(Section):
    """The stand-in network of a neuromorphic job (when no policy is given)."""

    n_hidden: Count = 128
    steps: Count = 20
    seed: NonNegInt = 0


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
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"calibration job file {p} does not exist") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(f"calibration job {p}: cannot parse TOML ({err})") from None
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
    return {
        "name": data["name"],
        "kind": kind,
        # What the file set (the jobs' own defaults apply to the rest, and the record keeps
        # the settings as given).
        "settings": checked.model_dump(exclude_unset=True),
        "source": str(p),
    }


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
    cls, options = resolve(profile)
    avail = cls.availability(options)
    if not avail.ok:
        raise BackendUnavailable(f"{profile.name}: {avail.reason}")
    if "calibration" in type(options).model_fields:
        options = options.model_copy(update={"calibration": None})
    return cls(profile, options)


def default_record_path(backend) -> Path:
    """Where a backend's record goes: the record its profile names, else ``calibration/records``."""
    named = getattr(backend.profile, "options", {}).get("calibration")
    if named:
        return records.resolve_record_path(named, backend.profile.source)
    return Path("calibration") / "records" / f"{backend.name}.json"


def _device_fields(backend) -> dict[str, Any]:
    """A quantum record's device description as the device reports it."""
    target = getattr(backend, "device_target", None) or backend.target
    n = target.num_qubits
    cmap = target.build_coupling_map()
    if cmap is None or getattr(backend, "device", "x") is None:
        raise ConfigError(
            f"{backend.name} simulates an ideal device (no coupling map, no noise): there is "
            "nothing to calibrate; calibrate a noisy profile such as aer-noisy"
        )
    edges = sorted({tuple(sorted(e)) for e in cmap.get_edges()})

    def err(name: str, qargs: tuple[int, ...]) -> float:
        props = target[name].get(qargs) if name in target.operation_names else None
        return float(props.error) if props is not None and props.error is not None else 0.0

    confs = (
        backend._true_confusions(range(n))
        if hasattr(backend, "_true_confusions")
        else (backend.readout_confusions(range(n)))
    )
    fields: dict[str, Any] = {
        "num_qubits": n,
        "coupling_map": [list(e) for e in edges],
        "readout_confusion": [np.asarray(m, dtype=float).tolist() for m in confs],
        "gate_errors": {},
        "gate_durations": {},
    }
    for name in ("sx", "x"):
        if name in target.operation_names:
            fields["gate_errors"][name] = [err(name, (q,)) for q in range(n)]
    g2 = two_qubit_gate(target)
    if g2 is not None:
        fields["gate_errors"][g2] = {
            f"{a}-{b}": err(g2, (a, b) if (a, b) in target[g2] else (b, a)) for a, b in edges
        }
    for name, label in (("sx", "sx"), (g2, "cx"), ("measure", "measure")):
        if name and name in target.operation_names:
            durs = [p.duration for p in target[name].values() if p is not None and p.duration]
            if durs:
                fields["gate_durations"][label] = float(np.median(durs))
    qp = target.qubit_properties
    if qp is not None and all(p is not None and p.t1 and p.t2 for p in qp):
        fields["t1"] = [float(p.t1) for p in qp]
        fields["t2"] = [float(p.t2) for p in qp]
    return fields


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
    if backend.kind == "quantum":
        rec.update(_device_fields(backend))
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
    and a stand-in network, :class:`qnm_hw.agent.workload.PriorRollouts`) is handed in.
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
            "inputs=, or a workload= that makes them (qnm_hw.agent.workload.PriorRollouts)"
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
        job: A job name, a job TOML path, or ``all``.
        out: Record path (default: the record the profile names, else
            ``calibration/records/<name>.json``).
        force: Replace an existing record this run cannot extend (stale or corrupt).
        network: Neuromorphic jobs: the :class:`NetworkSpec` to calibrate for (default: from
            ``workload``).
        inputs: Neuromorphic jobs: recorded network inputs (default: from ``workload``).
        workload: Neuromorphic jobs: makes the network and inputs not given (the command line
            passes :class:`qnm_hw.agent.workload.PriorRollouts`).
        progress: ``(phase, jobs done, jobs, {"job": name of the next job})`` before the first
            job and after each (:data:`qnm_hw.runs.driver.ProgressFn`'s shape).

    Returns:
        The record's path and the record.
    """
    specs = job_list(kind, job)
    backend = _bare_backend(backend_name, kind)
    try:
        path = Path(out) if out is not None else default_record_path(backend)
        rec = _start_record(backend, path, [s["name"] for s in specs], job == "all", force)
        spec_x = None
        if progress is not None:
            progress("calibration jobs", 0, len(specs), {"job": specs[0]["name"]})
        for done, s in enumerate(specs, start=1):
            if s["name"] == "readout":
                res = readout_job(backend, s["settings"])
                rec["readout_confusion"] = res["results"]["readout_confusion"]
                rec["correlated_readout"] = res["results"]["correlated_readout"]
                rec["sources"]["readout_confusion"] = "measured"
            elif s["name"] == "gates":
                res = gates_job(backend, s["settings"])
                rec["gate_errors"] = res["results"]["gate_errors"]
                rec["sources"]["gate_errors"] = "measured"
            elif s["name"] == "mitigation":
                if hasattr(backend, "apply_calibration"):
                    # Mitigate with what was measured, as the policy runtime will.
                    backend.apply_calibration(records.validate_record(dict(rec)))
                res = mitigation_job(backend, s["settings"])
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
        close = getattr(backend, "close", None)
        if callable(close):
            close()
    return path, rec


def _with_factors(backend, rec: dict[str, Any]):
    """The backend with the record's scale factors (timing measures the calibrated mapping)."""
    if "scale_factors" not in type(backend.options).model_fields or not rec.get("scale_factors"):
        return backend
    opts = backend.options.model_copy(update={"scale_factors": rec["scale_factors"]})
    return type(backend)(backend.profile, opts)
