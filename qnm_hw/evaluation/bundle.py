"""Policy bundles: the portable, code-free artifact of a trained hybrid policy.

A bundle is a folder::

    manifest.json    format + version, sha256 and size of every other file, training config,
                     environment (forest_uav_v0) and its obs/action layout, network and planner
                     shapes, which observation fields each reads (``observation``: the
                     hybrid's split), backends it was validated on, port checks
    network.nir      the spiking Q-network as a NIR graph (HDF5; nir_io.write_spec)
    planner.qpy      the planner's parameterised circuit template (QPY)
    planner.qasm     the same template as self-contained OpenQASM 3 (no include: runs verbatim
                     in Amazon Braket's simulator); the manifest's ``angle_map`` section says,
                     as data, how an observation binds its inputs (qnm_hw.hybrid.angle_map)
    planner_stdgates.qasm, planner.qasm2
                     the same in the dialects Cirq and pytket read (OpenQASM 3 with stdgates,
                     OpenQASM 2 as one parametrised gate; :mod:`qnm_hw.evaluation.qasm_dialects`)
    planner.json     the planner's parameters per agent and its settings (state_dict, JSON)
    policy.json      the prior and safety settings the policy runs with

:func:`export_bundle` writes it into a temporary sibling folder and renames it into place, so a
bundle is either complete or absent. :func:`load_bundle` never executes anything from it: JSON
(strict: no NaN), HDF5 through NIR's checked reader, QPY after a magic check; every file's hash
and size must match the manifest, file names must be plain names inside the folder (no path
traversal, no links), pickles are named and refused, and every shape must fit the environment.
"""

from __future__ import annotations

import hashlib
import io
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import pydantic
from pydantic import Field
from qiskit import qasm3, qpy

from qnm_hw.algorithms.registry import load_algorithm
from qnm_hw.core.atomic import (
    check_output_path,
    dir_mode,
    read_regular,
    sha256_file,
    stale_temporaries,
    write_atomic,
    write_bytes_atomic,
    write_json_atomic,
)
from qnm_hw.core.config import load_config
from qnm_hw.core.errors import FileFormatError, UserError
from qnm_hw.core.parsing import loads_json
from qnm_hw.core.provenance import library_versions, utc_now
from qnm_hw.env.layout import ACTIONS, OBS_DIM, OBS_LAYOUT
from qnm_hw.evaluation.qasm_dialects import planner_qasm2, planner_qasm_stdgates
from qnm_hw.evaluation.qpy_header import QpyHeaderError, read_qpy_header
from qnm_hw.hardware.neuromorphic import declared_dynamics
from qnm_hw.hardware.neuromorphic.nir_flavours import DEFAULT_FLAVOUR
from qnm_hw.hardware.neuromorphic.nir_flavours import flavour as get_flavour
from qnm_hw.hardware.neuromorphic.nir_io import spec_from_bytes, write_spec
from qnm_hw.hardware.neuromorphic.spec import MAX_NEURONS
from qnm_hw.hybrid import (
    N_PLANS,
    PLAN_FEATURE_DIM,
    PortablePolicy,
    SafetyConfig,
    angle_map_spec,
    make_planner,
    observation_split,
)
from qnm_hw.runs.directory import RunDirectory
from qnm_hw.runs.driver import checked_runner_state, load_run_config

BUNDLE_FORMAT = "qnm-hw-policy-bundle"
#: 2: the manifest is a strict typed model and port results live outside the bundle (version 1
#: manifests carried ``port_checks`` that ``port`` rewrote in place).
BUNDLE_VERSION = 2
ENVIRONMENT = "forest_uav_v0"
MAX_MANIFEST_BYTES = 1 << 20
MAX_FILE_BYTES = 64 << 20
_NAME = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
_QPY_MAGIC = b"QISKIT"
#: Role -> file name written by :func:`export_bundle`.
FILES = {
    "network": "network.nir",
    "planner_qpy": "planner.qpy",
    "planner_qasm": "planner.qasm",
    "planner_qasm_stdgates": "planner_stdgates.qasm",
    "planner_qasm2": "planner.qasm2",
    "planner_params": "planner.json",
    "policy": "policy.json",
}
#: Roles a bundle of an earlier export may lack (verified when listed, never required).
OPTIONAL_ROLES = {"planner_qasm_stdgates", "planner_qasm2"}


# ------------------------------------------------------------------------ the manifest model
class _Strict(pydantic.BaseModel):
    """Strict: no unknown keys, no coercion (a string is not a number, a list not a table)."""

    model_config = pydantic.ConfigDict(extra="forbid", strict=True, frozen=True)


Count = Annotated[int, Field(ge=0, le=1_000_000)]
Text = Annotated[str, Field(max_length=4096)]


class FileEntry(_Strict):
    """One bundle file: its role, hash and size."""

    role: Literal[
        "network",
        "planner_qpy",
        "planner_qasm",
        "planner_qasm_stdgates",
        "planner_qasm2",
        "planner_params",
        "policy",
    ]
    sha256: Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")]
    bytes: Annotated[int, Field(ge=0, le=MAX_FILE_BYTES)]


class EnvironmentEntry(_Strict):
    """The environment the policy was trained on (its config is checked by the run config)."""

    name: Literal["forest_uav_v0"]
    config: dict[str, Any]


class TrainingEntry(_Strict):
    """Where the policy came from; ``config`` is validated as a run config on load."""

    run: Text
    checkpoint: Annotated[str, Field(pattern=r"^ep-[0-9]{6,}$")]
    config: dict[str, Any]


class NetworkEntry(_Strict):
    """Shapes and timing of the spiking Q-network (checked against network.nir)."""

    n_in: Annotated[int, Field(ge=1, le=MAX_NEURONS)]
    n_hidden: Annotated[int, Field(ge=1, le=MAX_NEURONS)]
    n_out: Annotated[int, Field(ge=1, le=MAX_NEURONS)]
    n_guard: Annotated[int, Field(ge=0, le=MAX_NEURONS)]
    steps: Annotated[int, Field(ge=1, le=10_000)]
    dt: Annotated[float, Field(gt=0.0, le=0.1)]
    dynamics: Annotated[str, Field(max_length=64)]


class PlannerEntry(_Strict):
    """Shape of the quantum planner (checked against planner.json and planner.qpy)."""

    kind: Literal["qaoa", "vqc"]
    depth: Annotated[int, Field(ge=1, le=10)]
    n_agents: Annotated[int, Field(ge=1, le=256)]
    num_params: Count
    circuit_qubits: Annotated[int, Field(ge=1, le=1024)]
    circuit_parameters: Count


FieldNames = Annotated[list[Annotated[str, Field(max_length=64)]], Field(max_length=64)]


class ObservationEntry(_Strict):
    """Which observation fields each module reads (``[quantum] observation``; hybrid.split)."""

    mode: Literal["full", "split"]
    network: FieldNames
    network_plan_features: Annotated[int, Field(ge=0, le=64)]
    planner_cost: FieldNames
    planner_feasibility: FieldNames


class Validation(_Strict):
    """A backend pair the policy was validated on (export: the training evaluation)."""

    quantum: Text
    neuro: Text
    check: Text
    date: Text


class Manifest(_Strict):
    """``manifest.json`` of a bundle (format version 2)."""

    format: Literal["qnm-hw-policy-bundle"]
    format_version: Literal[2]
    created: Text
    versions: dict[str, Text]
    environment: EnvironmentEntry
    layout: dict[str, Any]
    algorithm: Annotated[str, Field(pattern=r"^[a-z][a-z0-9_-]{0,63}$")]
    training: TrainingEntry
    network: NetworkEntry
    planner: PlannerEntry
    files: dict[Annotated[str, Field(pattern=_NAME)], FileEntry]
    validated_on: Annotated[list[Validation], Field(max_length=1000)]
    angle_map: dict[str, Any]
    #: Absent in bundles exported before the observation split: both modules read everything.
    observation: ObservationEntry | None = None


class QuantumSettings(_Strict):
    """The planner settings of policy.json (ranges as in the run config)."""

    planner: Literal["qaoa", "vqc"]
    depth: Annotated[int, Field(ge=1, le=10)]
    shots: Annotated[int, Field(ge=1, le=1_000_000)]
    replan_every: Annotated[int, Field(ge=1, le=1000)]
    amplitude_masking: bool
    mitigation: list[Literal["readout", "zne"]] | Literal["auto"]


class NeuroSettings(_Strict):
    """The spiking network settings of policy.json."""

    steps_per_decision: Annotated[int, Field(ge=1, le=10_000)]
    guard: bool


class PriorSettings(_Strict):
    """The plan prior of policy.json."""

    plan_prior: Text
    temperature: Annotated[float, Field(gt=0.0, le=1000.0)] | None
    cost_weights: dict[str, Annotated[float, Field(ge=-1000.0, le=1000.0)]] | None
    action_prior: Text


class PolicySettings(_Strict):
    """``policy.json``: the prior and safety settings the policy runs with."""

    safety: dict[str, Any]
    prior: PriorSettings
    quantum: QuantumSettings
    neuro: NeuroSettings


#: Planner angles (radians) accepted from a bundle; training moves them by ~lr per update, so
#: anything beyond this is not a trained policy (and 1e300 would overflow the circuits).
MAX_ANGLE = 1e4
Angle = Annotated[float, Field(ge=-MAX_ANGLE, le=MAX_ANGLE, allow_inf_nan=False)]


class PlannerSettings(_Strict):
    """The planner config inside planner.json (ranges as in the run config)."""

    kind: Literal["qaoa", "vqc"]
    n_agents: Annotated[int, Field(ge=1, le=256)]
    depth: Annotated[int, Field(ge=1, le=10)]
    lr: Annotated[float, Field(gt=0.0, le=10.0)]
    kl_weight: Annotated[float, Field(ge=0.0, le=100.0)]
    temporal_weight: Annotated[float, Field(ge=0.0, le=100.0)]
    shots: Annotated[int, Field(ge=1, le=1_000_000)]
    seed: Annotated[int, Field(ge=0, le=2**63 - 1)]
    prior_temperature: Annotated[float, Field(gt=0.0, le=1000.0)]
    cost_weights: dict[str, Annotated[float, Field(ge=-1000.0, le=1000.0)]]
    mask: bool
    observation: Literal["full", "split"] = "full"


class PlannerState(_Strict):
    """planner.json: the planner's ``state_dict``."""

    format: Text
    version: int
    config: PlannerSettings
    params: Annotated[list[Annotated[list[Angle], Field(max_length=10_000)]], Field(max_length=256)]
    params_prev: Annotated[
        list[Annotated[list[Angle], Field(max_length=10_000)]], Field(max_length=256)
    ]
    rng: dict[str, Any]


def _model_error(bundle: Path, what: str, err: pydantic.ValidationError) -> FileFormatError:
    """One line: the first bad field, what it is, and the accepted type or range."""
    e = err.errors(include_url=False)[0]
    where = ".".join(str(p) for p in e["loc"]) or "(top level)"
    got = repr(e.get("input"))
    got = got if len(got) <= 40 else got[:37] + "..."
    more = f" (and {len(err.errors()) - 1} more)" if len(err.errors()) > 1 else ""
    return _fail(bundle, f"{what} field {where}: {e['msg']}, got {got}{more}; re-export the bundle")


def validate_policy_settings(bundle: Path, data: Any) -> dict[str, Any]:
    """policy.json checked against :class:`PolicySettings` (its safety as the run config's)."""
    try:
        PolicySettings.model_validate(data)
        SafetyConfig.model_validate(data["safety"])
    except pydantic.ValidationError as err:
        raise _model_error(bundle, "policy.json", err) from None
    return data


@dataclass
class Bundle:
    """A loaded, verified bundle.

    Attributes:
        path: The bundle folder.
        manifest: The manifest (verified).
        spec: The spiking network.
        planner_state: The planner's ``state_dict`` (load it with ``load_state_dict``).
        template: The planner circuit from QPY.
        qasm: The OpenQASM 3 text.
        policy: The prior and safety settings.
        config: The training run config (:class:`~qnm_hw.core.config.RunConfig`).
    """

    path: Path
    manifest: dict[str, Any]
    spec: Any
    planner_state: dict[str, Any]
    template: Any
    qasm: str
    policy: dict[str, Any]
    config: Any


def layout_description() -> dict[str, Any]:
    """The environment's observation/action layout, as stored in a manifest."""
    return {
        "obs_dim": OBS_DIM,
        "obs_fields": [[k, s.start, s.stop] for k, s in OBS_LAYOUT.items()],
        "actions": list(ACTIONS),
        "n_actions": len(ACTIONS),
        "plan_feature_dim": PLAN_FEATURE_DIM,
        "n_plans": N_PLANS,
        "network_inputs": "observation (obs_dim) then plan features (plan_feature_dim)",
    }


def _is_pickle(head: bytes) -> bool:
    return len(head) >= 2 and head[0] == 0x80 and head[1] in (2, 3, 4, 5)


def _json_bytes(data: bytes, path: Path, what: str) -> Any:
    if _is_pickle(data[:2]):
        raise FileFormatError(
            f"{path} is a Python pickle, not JSON; refused (loading a pickle runs code)"
        )
    return loads_json(data, f"bundle file {path} ({what})")


def planner_qasm(template: Any) -> str:
    """Self-contained OpenQASM 3 of the planner: every gate defined from ``U`` and ``ctrl @``.

    ``include "stdgates.inc"`` (qiskit's default) is not resolvable by every consumer (Amazon
    Braket's simulator refuses it), so the standard gates are written out as definitions.
    """
    return qasm3.dumps(template, includes=[], basis_gates=("U",))


def policy_settings(config: Any, planner_state: dict[str, Any]) -> dict[str, Any]:
    """The prior and safety settings a policy runs with (``policy.json``)."""
    q, n = config.quantum, config.neuro
    pc = planner_state["config"]
    return {
        "safety": config.safety.model_dump(mode="json"),
        "prior": {
            "plan_prior": "softmax(-C/T) over feasible plans (qnm_hw.hybrid.plans.plan_prior)",
            "temperature": pc.get("prior_temperature"),
            "cost_weights": pc.get("cost_weights"),
            "action_prior": "qnm_hw.safety.prior.prior_actions (rule-based)",
        },
        "quantum": {
            "planner": q.planner,
            "depth": q.depth,
            "shots": q.shots,
            "replan_every": q.replan_every,
            "amplitude_masking": q.amplitude_masking,
            "mitigation": q.mitigation,
        },
        "neuro": {"steps_per_decision": n.steps_per_decision, "guard": n.guard},
    }


def _trained_policy(run_dir: str | Path, config: Any) -> tuple[str, Any, dict, Any, dict]:
    """The newest verified checkpoint's tag, network, planner state, template and angle map.

    Read straight into a policy object: no environment, learner or backend is built, so a run
    trained on a backend this machine lacks still exports.
    """
    cls = load_algorithm(config.algo)
    if not issubclass(cls, PortablePolicy):
        raise UserError(
            f"{run_dir} trained {config.algo!r}; only a PortablePolicy (spiking network + "
            "quantum planner, e.g. hybrid) exports as a bundle"
        )
    rd = RunDirectory(run_dir)
    latest = rd.load_latest()
    if latest is None:
        raise UserError(f"{run_dir} has no verified checkpoint to export; train it first")
    tag, ckpt = latest
    # What the weights were trained through: the run's neuromorphic profile's declared
    # dynamics (which state the constants they imply).
    trained = declared_dynamics(config.neuro.backend)
    try:
        checked_runner_state(ckpt)
    except KeyError as err:
        raise FileFormatError(
            f"checkpoint {rd.ckpt_dir / tag} verifies but lacks {err}; it was not written by "
            "a run of this version"
        ) from None
    try:
        policy = cls.policy_from_checkpoint(config, ckpt, trained)
    except (KeyError, TypeError, ValueError) as err:
        raise FileFormatError(
            f"checkpoint {rd.ckpt_dir / tag} verifies but does not hold a {config.algo} policy "
            f"({type(err).__name__}: {str(err)[:120]})"
        ) from None
    planner = policy.planner
    spec = trained.conform(policy.policy_spec())
    return tag, spec, planner.state_dict(), planner.template, angle_map_spec(planner)


def _manifest(
    run_dir: str | Path,
    config: Any,
    tag: str,
    spec: Any,
    planner_state: dict,
    template: Any,
    files: dict,
    angle_map: dict,
) -> dict[str, Any]:
    pc = planner_state["config"]
    return {
        "format": BUNDLE_FORMAT,
        "format_version": BUNDLE_VERSION,
        "created": utc_now(),
        "versions": library_versions(),
        "environment": {"name": ENVIRONMENT, "config": config.env.model_dump(mode="json")},
        "layout": layout_description(),
        "algorithm": config.algo,
        "training": {
            "run": str(Path(run_dir).resolve()),
            "checkpoint": tag,
            "config": config.model_dump(mode="json"),
        },
        "network": {
            "n_in": spec.n_in,
            "n_hidden": spec.n_hidden,
            "n_out": spec.n_out,
            "n_guard": spec.n_guard,
            "steps": spec.steps,
            "dt": spec.dt,
            # What the network's decisions were trained for (also in network.nir).
            "dynamics": spec.dynamics,
        },
        "planner": {
            "kind": pc["kind"],
            "depth": pc["depth"],
            "n_agents": pc["n_agents"],
            "num_params": len(planner_state["params"][0]),
            "circuit_qubits": template.num_qubits,
            "circuit_parameters": template.num_parameters,
        },
        "files": files,
        "angle_map": angle_map,
        "observation": observation_split(config.quantum.observation).reads(),
        "validated_on": [
            {
                "quantum": config.quantum.backend,
                "neuro": config.neuro.backend,
                "check": "training evaluation",
                "date": utc_now(),
            }
        ],
    }


def _write_files(
    folder: Path, config: Any, spec: Any, planner_state: dict, template: Any, flavour: str
) -> dict:
    """Write every file but the manifest; returns their manifest entries (role, hash, size)."""
    write_spec(spec, folder / FILES["network"], flavour)

    def qpy_writer(p: Path) -> None:
        with open(p, "wb") as fh:
            qpy.dump(template, fh)

    write_atomic(folder / FILES["planner_qpy"], qpy_writer)
    write_bytes_atomic(folder / FILES["planner_qasm"], planner_qasm(template).encode("utf-8"))
    for role, text in (
        ("planner_qasm_stdgates", planner_qasm_stdgates(template)),
        ("planner_qasm2", planner_qasm2(template)),
    ):
        write_bytes_atomic(folder / FILES[role], text.encode("utf-8"))
    write_json_atomic(folder / FILES["planner_params"], planner_state)
    write_json_atomic(folder / FILES["policy"], policy_settings(config, planner_state))
    return {
        name: {
            "role": role,
            "sha256": sha256_file(folder / name),
            "bytes": (folder / name).stat().st_size,
        }
        for role, name in FILES.items()
    }


def export_bundle(run_dir: str | Path, out: str | Path, flavour: str = DEFAULT_FLAVOUR) -> Path:
    """Export the newest verified checkpoint of a hybrid run as a bundle at ``out``.

    The bundle is written into a temporary folder beside ``out`` and renamed into place, so
    ``out`` either is a whole bundle or does not exist. ``flavour`` is network.nir's NIR flavour
    (:mod:`qnm_hw.hardware.neuromorphic.nir_flavours`); every flavour loads back.

    Raises:
        UserError: not a portable policy's run, no checkpoint, ``out`` already exists, or an
            unknown flavour / one that does not carry the network's dynamics.
    """
    get_flavour(flavour)
    out = check_output_path(out, folder=True, what="bundle folder")
    if out.exists():
        raise UserError(f"{out} already exists; choose another --out (bundles are never merged)")
    config = load_run_config(run_dir)
    with RunDirectory(run_dir).reading():  # never a checkpoint a writer is pruning
        tag, spec, planner_state, template, angle_map = _trained_policy(run_dir, config)
    get_flavour(flavour, spec.dynamics)  # refused before anything is written
    out.parent.mkdir(parents=True, exist_ok=True)
    # A killed export leaves its temporary folder (never the bundle): clear those first.
    for stale in stale_temporaries(out.parent, out.name, folders=True):
        shutil.rmtree(stale, ignore_errors=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        files = _write_files(tmp, config, spec, planner_state, template, flavour)
        manifest = _manifest(run_dir, config, tag, spec, planner_state, template, files, angle_map)
        Manifest.model_validate(manifest)  # what is written must load back
        write_json_atomic(tmp / "manifest.json", manifest)
        os.chmod(tmp, dir_mode())  # mkdtemp makes it 0700: give it the umask's mode
        os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


# ---------------------------------------------------------------------------------- loading
def _fail(path: Path, what: str) -> FileFormatError:
    return FileFormatError(f"policy bundle {path}: {what}")


def read_manifest(path: str | Path) -> dict[str, Any]:
    """The manifest of a bundle folder, checked against :class:`Manifest` (files not yet)."""
    bundle = Path(path)
    if not bundle.is_dir():
        raise UserError(f"policy bundle {bundle} is not a folder; give the folder export wrote")
    mpath = bundle / "manifest.json"
    if mpath.is_symlink() or not os.path.lexists(mpath):
        raise _fail(bundle, "has no manifest.json (not a bundle, or an incomplete copy)")
    raw = read_regular(mpath, MAX_MANIFEST_BYTES, "bundle manifest")
    m = _json_bytes(raw, mpath, "manifest.json")
    if not isinstance(m, dict) or m.get("format") != BUNDLE_FORMAT:
        raise _fail(bundle, f"manifest.json is not a {BUNDLE_FORMAT} manifest")
    if m.get("format_version") != BUNDLE_VERSION:
        raise _fail(
            bundle,
            f"format version {m.get('format_version')!r} is unknown (this build reads version "
            f"{BUNDLE_VERSION}); export the policy again with this version of qnm-hw",
        )
    for name in m.get("files", {}) if isinstance(m.get("files"), dict) else ():
        if ".." in name or "/" in name:
            raise _fail(
                bundle,
                f"manifest names file {name!r}: only plain file names inside the bundle "
                "are allowed (path traversal refused)",
            )
    try:
        model = Manifest.model_validate(m)
    except pydantic.ValidationError as err:
        raise _model_error(bundle, "manifest.json", err) from None
    roles = {entry.role: name for name, entry in model.files.items()}
    missing = sorted(set(FILES) - OPTIONAL_ROLES - set(roles))
    if missing or len(roles) != len(model.files):
        raise _fail(bundle, f"manifest must list one file per role; lacks {missing or 'none'}")
    if m["layout"] != layout_description():
        raise _fail(
            bundle,
            "its observation/action layout does not match this environment's (shapes differ); "
            "the policy cannot run here: retrain or export with a matching version",
        )
    m["_roles"] = roles
    m["_sha256"] = hashlib.sha256(raw).hexdigest()
    return m


def _verified(bundle: Path, name: str, entry: dict[str, Any]) -> bytes:
    """A bundle file's bytes, read once (bounded by its manifest size) and hash-checked."""
    p = bundle / name
    if p.is_symlink() or not os.path.lexists(p) or p.resolve().parent != bundle.resolve():
        raise _fail(bundle, f"{name} is missing or is not a plain file inside the bundle")
    data = read_regular(p, entry["bytes"], "bundle file")
    if len(data) != entry["bytes"]:
        raise _fail(
            bundle,
            f"{name} is {len(data)} bytes, the manifest says {entry['bytes']} (truncated or "
            "modified)",
        )
    if hashlib.sha256(data).hexdigest() != entry["sha256"]:
        raise _fail(
            bundle,
            f"{name} does not match its sha256 in the manifest (modified or "
            "corrupt); re-export the bundle",
        )
    if _is_pickle(data[:2]):
        raise _fail(bundle, f"{name} is a Python pickle; refused (loading a pickle runs code)")
    return data


def load_bundle(path: str | Path) -> Bundle:
    """Load and verify a bundle (see module docstring); raises FileFormatError on any doubt."""
    bundle = Path(path)
    m = read_manifest(bundle)
    roles = m.pop("_roles")
    m.pop("_sha256")
    raw = {role: _verified(bundle, name, m["files"][name]) for role, name in roles.items()}
    spec = spec_from_bytes(raw["network"], bundle / roles["network"])
    config = _training_config(bundle, m)
    _check_network(bundle, m, spec, config)
    state, planner = _planner(bundle, raw["planner_params"], config)
    if config.env.model_dump(mode="json") != m["environment"]["config"]:
        raise _fail(bundle, "the manifest's environment config differs from its training config")
    qubits = m["planner"]["circuit_qubits"]
    template = _circuit(bundle, raw["planner_qpy"], planner.template, qubits)
    try:
        qasm = raw["planner_qasm"].decode("utf-8")
    except UnicodeDecodeError:
        raise _fail(bundle, "planner.qasm is not UTF-8 text") from None
    if not qasm.lstrip().startswith("OPENQASM 3"):
        raise _fail(bundle, "planner.qasm is not OpenQASM 3")
    policy = validate_policy_settings(
        bundle, _json_bytes(raw["policy"], bundle / roles["policy"], "policy.json")
    )
    return Bundle(bundle, m, spec, state, template, qasm, policy, config)


def _check_network(bundle: Path, m: dict[str, Any], spec: Any, config: Any) -> None:
    """The network's shapes fit the environment and the observation split it was trained on."""
    lay = m["layout"]
    split = observation_split(config.quantum.observation)
    if m.get("observation", split.reads()) != split.reads():
        raise _fail(
            bundle,
            "the manifest's observation fields differ from what its training config's "
            f"[quantum] observation = {split.mode!r} reads; re-export the bundle",
        )
    want_in = split.n_network_inputs
    if spec.n_in != want_in or spec.n_actions != lay["n_actions"]:
        raise _fail(
            bundle,
            f"network takes {spec.n_in} inputs and gives {spec.n_actions} action values; the "
            f"environment needs {want_in} inputs ({want_in - lay['plan_feature_dim']} "
            f"observation ({split.mode}) + {lay['plan_feature_dim']} plan features) and "
            f"{lay['n_actions']} actions",
        )
    net = m["network"]
    if (net["n_in"], net["n_hidden"], net["n_out"]) != (spec.n_in, spec.n_hidden, spec.n_out):
        raise _fail(bundle, "network.nir does not have the shapes the manifest declares")


def _training_config(bundle: Path, m: dict[str, Any]) -> Any:
    try:
        config = load_config(preset=None, overrides=m["training"]["config"])
    except UserError as err:
        raise _fail(bundle, f"training config is invalid ({err})") from None
    return config


def _planner(bundle: Path, raw: bytes, config: Any) -> tuple[dict[str, Any], Any]:
    """planner.json checked against :class:`PlannerState`, loaded into a planner."""
    state = _json_bytes(raw, bundle / FILES["planner_params"], "planner.json")
    try:
        typed = PlannerState.model_validate(state)
    except pydantic.ValidationError as err:
        raise _model_error(bundle, "planner.json", err) from None
    pc = typed.config
    if pc.n_agents != config.env.n_agents:
        raise _fail(
            bundle, f"planner holds {pc.n_agents} agents, the training config {config.env.n_agents}"
        )
    if pc.observation != config.quantum.observation:
        raise _fail(
            bundle,
            f"planner reads the {pc.observation!r} observation, the training config "
            f"{config.quantum.observation!r}; re-export the bundle",
        )
    try:
        planner = make_planner(
            pc.kind, n_agents=pc.n_agents, depth=pc.depth, observation=pc.observation
        )
        planner.load_state_dict(state)
    except UserError as err:
        raise _fail(bundle, f"planner.json: {err}") from None
    except (TypeError, ValueError, KeyError):
        raise _fail(bundle, "planner.json has no valid planner state (rng)") from None
    return state, planner


def _check_qpy_header(bundle: Path, raw: bytes, expected: Any, manifest_qubits: int) -> None:
    """planner.qpy's header (read by us) declares the manifest's and the template's circuit.

    Before qiskit's reader sees the file: it allocates what the header declares, and a
    declared 2^32-1 qubits aborts the process (:mod:`qnm_hw.evaluation.qpy_header`).
    """
    try:
        h = read_qpy_header(raw)
    except QpyHeaderError as err:
        raise _fail(bundle, f"planner.qpy is refused before parsing: {err}") from None
    if h.num_qubits != manifest_qubits or manifest_qubits != expected.num_qubits:
        raise _fail(
            bundle,
            f"planner.qpy declares {h.num_qubits} qubits, the manifest {manifest_qubits} and the "
            f"planner settings {expected.num_qubits}; refused before parsing",
        )
    declared = (h.num_clbits, h.num_instructions, h.num_vars)
    if declared != (expected.num_clbits, len(expected.data), 0) or any(
        size > h.num_qubits + h.num_clbits for size in h.register_sizes
    ):
        raise _fail(
            bundle,
            f"planner.qpy declares (clbits, instructions, vars) {declared}, registers "
            f"{list(h.register_sizes)}: not the planner's template; refused before parsing",
        )


def _circuit(bundle: Path, raw: bytes, expected: Any, manifest_qubits: int) -> Any:
    """planner.qpy parsed from its verified bytes; it must be the planner's template."""
    if raw[: len(_QPY_MAGIC)] != _QPY_MAGIC:
        raise _fail(bundle, "planner.qpy is not a QPY file")
    _check_qpy_header(bundle, raw, expected, manifest_qubits)
    try:
        circuits = qpy.load(io.BytesIO(raw))
    except Exception as err:  # qpy raises many types on damaged input
        raise _fail(bundle, f"planner.qpy is damaged ({type(err).__name__})") from None
    if len(circuits) != 1 or (
        circuits[0].num_qubits,
        circuits[0].num_parameters,
        dict(circuits[0].count_ops()),
    ) != (expected.num_qubits, expected.num_parameters, dict(expected.count_ops())):
        raise _fail(bundle, "planner.qpy is not the circuit the planner settings describe")
    return circuits[0]


def manifest_digest(path: str | Path) -> str:
    """SHA-256 of a bundle's manifest (it names every file's hash: the bundle's identity)."""
    return read_manifest(path)["_sha256"]
