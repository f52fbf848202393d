"""Backend profiles and the implementations they name.

A *profile* is a small TOML file (``backends/<name>.toml``) that names its kind
(``quantum`` or ``neuromorphic``), its implementation and the implementation's options.
An *implementation* is a :class:`Backend` subclass published under the entry-point group
``qnm_hw.backends`` (see ``pyproject.toml``), so a third-party package adds a backend by
declaring an entry point of its own: there is no list kept in sync by hand.

Profiles are looked up, in order, among those registered in this process, in the folders of
``$QNM_HW_BACKENDS_PATH`` (``os.pathsep``-separated) and in the profiles shipped with the
package; a profile can also be given as a path to a TOML file.

In-process, without packaging (as Qiskit and PennyLane take a backend or device object):
:func:`register_implementation` adds a class under a name, :func:`register_profile` a profile
of it, and :func:`create_backend` also takes a :class:`Backend` instance or subclass. What this
means for trust: a profile only *names* an implementation, an entry point an installed package
declared or a class the user's own Python registered; reading a profile, a config or a bundle
never imports a module it names. Registrations live in this process only: a subprocess
(``compare``'s local or Ray executors, the CLI) sees the entry points and profile files alone.
"""

from __future__ import annotations

import abc
import os
from dataclasses import dataclass, field
from functools import cache
from importlib import metadata, resources
from pathlib import Path
from types import UnionType
from typing import Annotated, Any, ClassVar, Literal, Union, get_args, get_origin

import pydantic

from qnm_hw.core.atomic import check_name, read_text_regular
from qnm_hw.core.errors import BackendUnavailable, ConfigError
from qnm_hw.core.parsing import loads_toml

ENTRY_POINT_GROUP = "qnm_hw.backends"
KINDS = ("quantum", "neuromorphic")
_PROFILE_KEYS = {"name", "kind", "implementation", "description", "options"}
#: Implementations and profiles registered in this process (:func:`register_implementation`).
_LOCAL_IMPLEMENTATIONS: dict[str, type[Backend]] = {}
_LOCAL_PROFILES: dict[str, Profile] = {}


class BackendOptions(pydantic.BaseModel):
    """Base of every implementation's options model: unknown keys are errors, not ignored."""

    model_config = pydantic.ConfigDict(extra="forbid", frozen=True)


@dataclass(frozen=True)
class Availability:
    """Whether a backend can run on this machine, and if not, why (one line, with the fix)."""

    ok: bool
    reason: str = ""


@dataclass(frozen=True)
class Profile:
    """A parsed backend profile.

    Attributes:
        name: Short stable name, e.g. ``aer-noisy``.
        kind: ``quantum`` or ``neuromorphic``.
        implementation: Entry-point name of the :class:`Backend` subclass.
        description: One line for ``qnm-hw backends``.
        options: Raw options table; validated by the implementation's ``Options`` model.
        source: Where the profile was read from.
    """

    name: str
    kind: str
    implementation: str
    description: str = ""
    options: dict[str, Any] = field(default_factory=dict)
    source: str = ""


class Backend(abc.ABC):
    """Common base of quantum and neuromorphic backends.

    Subclasses set ``kind`` and ``Options`` and may override :meth:`availability`, which must
    be cheap (imports and file checks only, no compute), because ``qnm-hw backends`` calls it
    for every profile.
    """

    kind: ClassVar[str]
    Options: ClassVar[type[BackendOptions]] = BackendOptions

    def __init__(self, profile: Profile, options: BackendOptions) -> None:
        self.profile = profile
        self.options = options

    @property
    def name(self) -> str:
        """The profile name this backend was created from."""
        return self.profile.name

    @classmethod
    def availability(cls, options: BackendOptions) -> Availability:
        """Say whether this implementation can run here with these options."""
        return Availability(True)


def _describe(annotation: Any) -> str:
    """What a type annotation accepts, in words.

    ``list[Literal['a', 'b']] | Literal['c']`` reads ``a list of 'a'/'b' or 'c'``.
    """
    origin, args = get_origin(annotation), get_args(annotation)
    if origin is Annotated:
        return _describe(args[0])
    if origin in (Union, UnionType):
        return " or ".join(_describe(a) for a in args if a is not type(None))
    if origin is Literal:
        return "/".join(repr(a) for a in args)
    if origin in (list, tuple):
        return f"a list of {_describe(args[0])}" if args else "a list"
    return getattr(annotation, "__name__", str(annotation))


def _field_of(model: Any, loc: tuple[Any, ...]) -> tuple[list[str], Any]:
    """The field path of an error location and that field's annotation.

    The rest of ``loc`` (after the field) is a list index or, inside a union, the tag pydantic
    gives the member it tried (``list[literal['readout','zne']]``). A shared run-config table
    is followed into the model registered for it (``registered_model``), which validates it.
    """
    path: list[str] = []
    annotation: Any = None
    for part in loc:
        fields = getattr(model, "model_fields", None) if isinstance(model, type) else None
        if not fields or part not in fields:
            break
        path.append(str(part))
        annotation = fields[part].annotation
        registered = getattr(annotation, "registered_model", None)
        model = registered() if isinstance(annotation, type) and registered else annotation
    return path, annotation


def _format_pydantic(err: pydantic.ValidationError, model: Any = None) -> str:
    parts: dict[str, str] = {}
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(root)"
        msg = e["msg"]
        error = e.get("ctx", {}).get("error")
        if e["type"] == "value_error" and error is not None:
            msg = str(error)  # our validators' own words, without pydantic's prefix
            key = getattr(error, "key", "")  # a nested key the error is about (NestedValueError)
            loc = f"{loc}.{key}" if key else loc
        if e["type"] == "extra_forbidden":
            msg = "unknown key (check the spelling; see the README for valid keys)"
        path, annotation = _field_of(model, tuple(e["loc"]))
        if get_origin(annotation) in (Union, UnionType) and len(path) < len(e["loc"]):
            # One error per union member reads as noise ("should be a valid list; should be
            # 'auto'"): say once what the field accepts, and what it got.
            loc = ".".join(path)
            msg = f"must be {_describe(annotation)}; got {e['input']!r}"
        parts.setdefault(loc, f"{loc}: {msg}")
    return "; ".join(parts.values())


class NestedValueError(ValueError):
    """A validator's error about a key nested inside the field it validates (``key``: dotted)."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(message)
        self.key = key


def validate_model(model: type[pydantic.BaseModel], data: Any, where: str) -> Any:
    """Validate ``data`` against ``model``, turning errors into one-line :class:`ConfigError`."""
    try:
        return model.model_validate(data)
    except pydantic.ValidationError as err:
        raise ConfigError(f"{where}: {_format_pydantic(err, model)}") from None


@cache
def _entry_points() -> dict[str, metadata.EntryPoint]:
    eps = {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}
    if not eps:
        raise BackendUnavailable(
            "no backend implementations are registered: install the package "
            "(`make install` or `pip install -e .`) so its entry points exist"
        )
    return eps


def load_entry_point(ep: metadata.EntryPoint, what: str) -> Any:
    """The object entry point ``ep`` names (``what``: how errors name it, e.g. ``job 'x'``).

    Raises:
        BackendUnavailable: its module fails to import (a plugin's missing dependency): a
            broken plugin must not take the registry's other entries down.
    """
    try:
        return ep.load()
    except Exception as err:
        raise BackendUnavailable(
            f"{what} ({ep.value}) failed to import: {err.__class__.__name__}: {err}"
        ) from None


@cache
def load_implementation(name: str) -> type[Backend]:
    """Import the implementation published under entry point ``name``.

    Raises:
        ConfigError: no such entry point.
        BackendUnavailable: it exists but fails to import (a plugin's missing dependency).
    """
    if name in _LOCAL_IMPLEMENTATIONS:
        return _LOCAL_IMPLEMENTATIONS[name]
    eps = _entry_points()
    if name not in eps:
        known = ", ".join(implementation_names())
        raise ConfigError(f"unknown implementation {name!r}; known: {known}")
    cls = load_entry_point(eps[name], f"implementation {name!r}")
    if not (isinstance(cls, type) and issubclass(cls, Backend)):
        raise BackendUnavailable(
            f"entry point {name} = {eps[name].value} is not a Backend subclass"
        )
    return cls


def implementation_names() -> list[str]:
    """Names of all registered implementations (entry points and in-process), without importing."""
    return sorted(set(_entry_points()) | set(_LOCAL_IMPLEMENTATIONS))


def register_implementation(name: str, cls: type[Backend]) -> None:
    """Make ``cls`` the implementation ``name`` in this process, as an entry point would.

    Raises:
        ConfigError: ``cls`` is not a :class:`Backend` subclass, or ``name`` is an installed
            entry point's or already another class's (names are never rebound).
    """
    if not (isinstance(cls, type) and issubclass(cls, Backend)) or not hasattr(cls, "kind"):
        raise ConfigError(
            f"implementation {name!r} must be a QuantumBackend or "
            f"NeuromorphicBackend subclass, got {cls!r}"
        )
    if name in _entry_points() or _LOCAL_IMPLEMENTATIONS.get(name, cls) is not cls:
        raise ConfigError(f"implementation name {name!r} is taken; register under another name")
    _LOCAL_IMPLEMENTATIONS[name] = cls


def register_profile(
    name: str, implementation: str, options: dict[str, Any] | None = None, description: str = ""
) -> Profile:
    """Add a profile of a registered implementation to this process (checked now).

    The profile is then found by name everywhere a profile name is taken (``run`` configs,
    :func:`qnm_hw.hardware.quantum.load_backend`, the conformance kit), before profile files.

    Raises:
        ConfigError: an unknown implementation, invalid options, or a name already used.
    """
    cls = load_implementation(implementation)
    profile = Profile(
        name,
        cls.kind,
        implementation,
        description,
        dict(options or {}),
        source="registered in this process",
    )
    resolve(profile)
    taken = {p.name for p in list_profiles()} - {name if name in _LOCAL_PROFILES else ""}
    if name in taken or _LOCAL_PROFILES.get(name, profile) != profile:
        raise ConfigError(f"backend profile {name!r} already exists; register under another name")
    _LOCAL_PROFILES[name] = profile
    return profile


def profile_dirs() -> list[Path]:
    """Folders searched for profiles, user folders first."""
    dirs = [Path(p) for p in os.environ.get("QNM_HW_BACKENDS_PATH", "").split(os.pathsep) if p]
    dirs.append(Path(str(resources.files("qnm_hw") / "profiles")))
    return dirs


def parse_profile(text: str, source: str) -> Profile:
    """Parse and check the shape of a profile's TOML text."""
    data = loads_toml(text, source, ConfigError)
    unknown = set(data) - _PROFILE_KEYS
    if unknown:
        raise ConfigError(
            f"{source}: unknown profile keys {sorted(unknown)}; allowed: {sorted(_PROFILE_KEYS)}"
        )
    for key in ("name", "kind", "implementation"):
        if not isinstance(data.get(key), str) or not data[key]:
            raise ConfigError(f"{source}: profile needs a non-empty string '{key}'")
    check_name(data["name"], f"{source}: profile name", ConfigError)  # it names report folders
    if data["kind"] not in KINDS:
        raise ConfigError(f"{source}: kind must be one of {list(KINDS)}, got {data['kind']!r}")
    options = data.get("options", {})
    if not isinstance(options, dict):
        raise ConfigError(f"{source}: [options] must be a table")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"{source}: description must be a string")
    return Profile(
        name=data["name"],
        kind=data["kind"],
        implementation=data["implementation"],
        description=description,
        options=options,
        source=source,
    )


MAX_PROFILE_BYTES = 1 << 20


def _read_profile_file(path: Path) -> Profile:
    text = read_text_regular(path, MAX_PROFILE_BYTES, "backend profile", ConfigError)
    return parse_profile(text, str(path))


def list_profiles() -> list[Profile]:
    """Every profile found, first occurrence of a name winning (user folders shadow shipped)."""
    seen: dict[str, Profile] = dict(_LOCAL_PROFILES)
    for folder in profile_dirs():
        if not folder.is_dir():
            continue
        for path in sorted(folder.glob("*.toml")):
            profile = _read_profile_file(path)
            if profile.name != path.stem:
                raise ConfigError(
                    f"{path}: profile name {profile.name!r} must match its file name {path.stem!r}"
                )
            seen.setdefault(profile.name, profile)
    return sorted(seen.values(), key=lambda p: (p.kind, p.name))


def load_profile(name_or_path: str | os.PathLike[str]) -> Profile:
    """Find a profile by name, or read it from a path to a TOML file."""
    text = os.fspath(name_or_path)
    if text in _LOCAL_PROFILES:
        return _LOCAL_PROFILES[text]
    if text.endswith(".toml") or os.sep in text:
        path = Path(text)
        if not os.path.lexists(path):
            raise ConfigError(f"backend profile file {path} does not exist")
        return _read_profile_file(path)
    for folder in profile_dirs():
        path = folder / f"{text}.toml"
        if path.is_file():
            return _read_profile_file(path)
    names = ", ".join(p.name for p in list_profiles())
    raise ConfigError(
        f"unknown backend {text!r}; known backends: {names} (or a path to a .toml profile)"
    )


def resolve(profile: Profile) -> tuple[type[Backend], BackendOptions]:
    """The implementation class of a profile and its validated options."""
    try:
        cls = load_implementation(profile.implementation)
    except ConfigError as err:
        raise ConfigError(f"profile {profile.name!r}: {err}") from None
    if cls.kind != profile.kind:
        raise ConfigError(
            f"profile {profile.name!r} says kind {profile.kind!r} but implementation "
            f"{profile.implementation!r} is {cls.kind!r}"
        )
    options = validate_model(cls.Options, profile.options, f"profile {profile.name!r} [options]")
    return cls, options


def availability(profile: Profile) -> Availability:
    """Whether a profile can run here; never raises for a well-formed profile."""
    try:
        cls, options = resolve(profile)
        return cls.availability(options)
    except (ConfigError, BackendUnavailable) as err:
        return Availability(False, str(err))


def check_backend(
    name_or_path: str | os.PathLike[str] | Profile, kind: str
) -> tuple[Profile, type[Backend], BackendOptions]:
    """Load a profile and check it is of ``kind`` and can run here, without building it.

    Raises:
        ConfigError: the profile is unknown, malformed or of another kind.
        BackendUnavailable: it cannot run here (the message says what is missing).
    """
    profile = name_or_path if isinstance(name_or_path, Profile) else load_profile(name_or_path)
    if profile.kind != kind:
        raise ConfigError(
            f"backend {profile.name!r} is a {profile.kind} backend; a {kind} backend is needed here"
        )
    cls, options = resolve(profile)
    avail = cls.availability(options)
    if not avail.ok:
        raise BackendUnavailable(f"{profile.name}: {avail.reason}")
    return profile, cls, options


BackendLike = Union[str, os.PathLike[str], Profile, "Backend", type["Backend"]]


def create_backend(name_or_path: BackendLike, kind: str) -> Backend:
    """Build the backend of a profile (checked with :func:`check_backend`).

    Also takes a :class:`Profile` (built as a profile file of it would be, nothing written), a
    :class:`Backend` instance (returned as it is) or subclass (built with its
    default options under a profile named after the class), after checking its kind.
    """
    if isinstance(name_or_path, Backend | type) and not isinstance(name_or_path, os.PathLike):
        return _in_process_backend(name_or_path, kind)
    profile, cls, options = check_backend(name_or_path, kind)
    return cls(profile, options)


def _in_process_backend(given: Backend | type, kind: str) -> Backend:
    cls = given if isinstance(given, type) else type(given)
    if not issubclass(cls, Backend) or getattr(cls, "kind", None) != kind:
        raise ConfigError(f"{cls.__name__} is not a {kind} backend; a {kind} backend is needed")
    if isinstance(given, Backend):
        return given
    options = cls.Options()
    avail = cls.availability(options)
    if not avail.ok:
        raise BackendUnavailable(f"{cls.__name__}: {avail.reason}")
    name = cls.__name__.lower()
    return cls(
        Profile(name, kind, f"<class {cls.__qualname__}>", source="in-process class"), options
    )
