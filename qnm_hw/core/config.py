"""Run configuration: one TOML file (or a shipped preset), validated on load, overridable by flags.

A run config has one table per part of the system. Every key is checked (unknown keys are
errors, so a typo never silently falls back to a default); ranges are checked too. Presets:

* ``paper`` — every setting of the paper's experiment (the paper's hyper-parameter table).
* ``demo`` — the same stack, small enough to finish in a few minutes on 2 cores.

Resolution order: preset (default ``demo``) < ``--config FILE`` < command-line flags.
"""

from __future__ import annotations

import inspect
import math
import os
import re
import textwrap
import tomllib
from functools import cache
from importlib import metadata, resources
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, Self, cast

import pydantic
import tomli_w
from pydantic import Field, SerializeAsAny

from qnm_hw.core.atomic import read_text_regular, write_bytes_atomic
from qnm_hw.core.errors import ConfigError
from qnm_hw.core.parsing import MAX_DEPTH as PARSE_DEPTH
from qnm_hw.core.parsing import depth, loads_toml
from qnm_hw.core.registry import NestedValueError, load_entry_point, validate_model

PRESETS = ("demo", "paper")
MAX_CONFIG_BYTES = 1 << 20
#: Deepest nesting of tables and lists inside a setting that is checked.
MAX_DEPTH = 32


class Section(pydantic.BaseModel):
    """A config table: unknown keys rejected, assignments validated, no NaN or infinity."""

    model_config = pydantic.ConfigDict(extra="forbid", validate_assignment=True)

    @pydantic.field_validator("*", mode="before")
    @classmethod
    def _finite(cls, value: Any) -> Any:
        return check_finite(value)


def check_finite(value: Any) -> Any:
    """``value``, if every number in it is finite.

    Raises:
        NestedValueError: a NaN or infinity, at its dotted key.
    """
    # TOML admits nan and inf; no setting of ours means anything with them, at any depth
    # (the free tables [env.options] and [algorithms.NAME] included).
    where = non_finite(value)
    if where is not None:
        raise NestedValueError(where, "must be a finite number, not nan or inf")
    return value


def non_finite(value: Any, depth: int = 0) -> str | None:
    """The dotted key of a NaN or infinity anywhere inside ``value`` (``""``: ``value`` itself).

    None when every number in it is finite. Tables nested deeper than :data:`MAX_DEPTH` count
    as not finite (no setting is that deep; the walk stays bounded).
    """
    if isinstance(value, float):
        return None if math.isfinite(value) else ""
    if depth > MAX_DEPTH:
        return "(nested too deeply)"
    items = (
        value.items()
        if isinstance(value, dict)
        else enumerate(value)
        if isinstance(value, list | tuple)
        else ()
    )
    for key, item in items:
        inner = non_finite(item, depth + 1)
        if inner is not None:
            return f"{key}.{inner}" if inner else str(key)
    return None


PosInt = Annotated[int, Field(ge=1, le=10_000_000)]
AlgoName = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[a-z0-9][a-z0-9_+-]*$")]
Prob = Annotated[float, Field(ge=0.0, le=1.0)]


class EnvConfig(Section):
    """The forest UAV environment (``qnm_hw.env.forest_uav_v0``).

    Attributes:
        size: Voxel grid (X, Y, Z).
        n_agents: Number of UAVs. At most 1,024; a larger fleet flies in the same world
            unless ``size`` (and ``options.n_dynamic_obstacles``) say otherwise: nothing
            scales by itself (docs/fleets.md has the settings that keep the paper's forest
            per agent).
        max_cycles: Episode length in steps (the paper's trajectory figure shows 50).
        sensor_radius: Local sensing radius in cells.
        options: Further keyword arguments of the environment constructor, checked by it.
    """

    size: tuple[Annotated[int, Field(ge=4, le=512)], ...] = (40, 40, 10)
    # The forest's own bound (qnm_hw.env.config): every part of a step is measured linear per
    # agent to 1,000 agents (docs/fleets.md).
    n_agents: Annotated[int, Field(ge=1, le=1024)] = 10
    max_cycles: Annotated[int, Field(ge=1, le=100_000)] = 50
    # The forest's own bound (its ray lookup table has 8**r entries: qnm_hw.env.config).
    sensor_radius: Annotated[int, Field(ge=1, le=6)] = 3
    options: dict[str, Any] = Field(default_factory=dict)

    @pydantic.field_validator("size")
    @classmethod
    def _three(cls, value: tuple[int, ...]) -> tuple[int, ...]:
        if len(value) != 3:
            raise ValueError("must be three integers [X, Y, Z]")
        return value

    def forest_kwargs(self) -> dict[str, Any]:
        """The forest's keyword arguments of this section (``options`` last, so they win).

        What ``qnm_hw.env.config.ForestConfig.from_kwargs`` validates: the one mapping the
        settings check and the hybrid's shield both read, so they see the same forest.
        """
        fields = {"size": tuple(self.size), "n_agents": self.n_agents}
        return {**fields, "max_cycles": self.max_cycles, "sensor_radius": self.sensor_radius,
                **self.options}  # fmt: skip


class SharedSection(Section):
    """A table the hybrid and other algorithms share, extended by the hybrid's own keys.

    The keys every algorithm may read live here, in ``qnm_hw.core``; the model a run config
    validates the table with is the one registered under :attr:`table` in the entry-point group
    ``qnm_hw.config_sections`` (:func:`section_model`; qnm-hw registers the hybrid's,
    :mod:`qnm_hw.hybrid.config`), a subclass adding the keys only its algorithm reads. A layer
    below the hybrid reads the shared keys through this type, never the hybrid's.
    """

    #: The run-config table (``quantum``, ``neuro``, ``safety``).
    table: ClassVar[str] = ""
    #: The order the table's keys are written in (None: the fields' order). A subclass's fields
    #: come after its base's; listing them here keeps the file as it reads.
    key_order: ClassVar[tuple[str, ...] | None] = None

    @classmethod
    def __pydantic_init_subclass__(cls, **kwargs: Any) -> None:
        super().__pydantic_init_subclass__(**kwargs)
        if cls.key_order is not None and sorted(cls.key_order) != sorted(cls.model_fields):
            raise TypeError(f"{cls.__name__}.key_order must list each of its fields once")

    @pydantic.model_serializer(mode="wrap")
    def _ordered(self, handler: pydantic.SerializerFunctionWrapHandler) -> Any:
        out = handler(self)
        if self.key_order is None or not isinstance(out, dict):
            return out
        return {key: out[key] for key in self.key_order if key in out}

    @classmethod
    def registered_model(cls) -> type[Self]:
        """The model registered for this table (:func:`section_model`), a subclass of ``cls``."""
        return cast(type[Self], section_model(cls.table, cls))


SECTION_GROUP = "qnm_hw.config_sections"


@cache
def section_model(table: str, base: type[SharedSection]) -> type[SharedSection]:
    """The model of run-config table ``table``: the class registered under that name.

    Entry-point group :data:`SECTION_GROUP` (``quantum = "pkg.module:Model"``); the model must
    subclass ``base``, the table's shared keys.

    Raises:
        ConfigError: none registered (an install without its entry points: reinstall), more
            than one, or one that is not a ``base`` subclass.
    """
    eps = [ep for ep in metadata.entry_points(group=SECTION_GROUP) if ep.name == table]
    if len(eps) != 1:
        found = ", ".join(ep.value for ep in eps) or "none"
        raise ConfigError(
            f"[{table}] needs one settings model in entry-point group {SECTION_GROUP!r}, found "
            f"{found}; reinstall qnm-hw (make install)"
        )
    model = load_entry_point(eps[0], f"[{table}] settings")
    if not (isinstance(model, type) and issubclass(model, base)):
        raise ConfigError(f"[{table}] settings {eps[0].value} is not a {base.__name__} subclass")
    return model


class QuantumSection(SharedSection):
    """The quantum side of a run (the hybrid's planner settings extend it).

    Attributes:
        backend: Quantum backend profile name or path (``qnm-hw backends`` lists them).
    """

    table: ClassVar[str] = "quantum"
    backend: str = "aer-noisy"


class NeuroSection(SharedSection):
    """The spiking Q-network (3 layers: input - hidden LIF - output LIF).

    The keys the spiking baselines build the same network from (``vdn-snn``, and ``vdn-dqn``
    its dense twin); the hybrid's learner settings extend them
    (:class:`qnm_hw.hybrid.config.NeuroConfig`).

    Attributes:
        backend: Neuromorphic backend profile name or path.
        n_hidden: Hidden LIF neurons.
        tau_rc: Membrane time constant (s); Nengo's default.
        tau_ref: Refractory period (s).
        tau_syn: Synaptic time constant (s).
        threshold: Spike threshold (normalised membrane voltage).
        dt: Simulator time step (s).
        steps_per_decision: Simulation steps per decision window.
        spike_energy_beta: Weight of the spike-energy penalty.
        surrogate_alpha: Steepness of the fast-sigmoid surrogate derivative.
        population: Output LIF neurons per action (the population-coded Q readout).
        dueling: Dueling readout: one more group of ``population`` neurons encodes the state
            value, the action groups only the advantages (at ``advantage_scale`` Q per spike),
            so the actions differ by many spikes instead of ~1 (see
            :mod:`qnm_hw.hardware.neuromorphic.spec`).
        advantage_scale: Fixed Q per advantage spike of the dueling readout.
    """

    table: ClassVar[str] = "neuro"
    backend: str = "nengo-cpu"
    n_hidden: Annotated[int, Field(ge=1, le=100_000)] = 128
    tau_rc: Annotated[float, Field(gt=0.0, le=10.0)] = 0.02
    tau_ref: Annotated[float, Field(ge=0.0, le=1.0)] = 0.002
    tau_syn: Annotated[float, Field(ge=0.0, le=10.0)] = 0.01
    threshold: Annotated[float, Field(gt=0.0, le=1000.0)] = 1.0
    dt: Annotated[float, Field(gt=0.0, le=0.1)] = 0.001
    steps_per_decision: Annotated[int, Field(ge=1, le=10_000)] = 20
    spike_energy_beta: Annotated[float, Field(ge=0.0, le=100.0)] = 0.05
    surrogate_alpha: Annotated[float, Field(gt=0.0, le=1000.0)] = 10.0
    population: Annotated[int, Field(ge=1, le=64)] = 8
    dueling: bool = True
    advantage_scale: Annotated[float, Field(gt=0.0, le=1000.0)] = 0.1


class TrainConfig(Section):
    """Training schedule (CTDE).

    Attributes:
        episodes: Training episodes.
        batch_size: Replay minibatch size.
        gamma: Discount factor.
        epsilon_start: Initial exploration rate.
        epsilon_end: Final exploration rate (linear decay over the run).
        updates_per_step: Learner updates per environment step.
        replay_ratio: Minibatch rows a per-agent learner (the hybrid's spiking DQN, which
            stores one transition per agent and step) draws per agent and step, over its
            ``updates_per_step`` updates; 0 (the default): ``batch_size`` rows per update
            whatever the fleet. At a fixed batch a larger fleet samples each transition less
            often (32 rows per step: 3.2 per agent at 10 agents, 0.032 at 1,000); a ratio
            grows the minibatch to keep it (:meth:`batch_for`; ``replay_ratio = 3.2`` keeps
            the paper's at any fleet size; docs/fleets.md says why the batch and not the
            updates).
        eval_every: Evaluate without exploration every k episodes.
        eval_episodes: Episodes per evaluation.
        checkpoint_every: Episodes between checkpoints.
        keep_checkpoints: Newest checkpoints kept on disk (older ones are removed); two, so a
            kill while the newest is written still leaves a verified one.
        tensorboard: Also write the metrics as TensorBoard scalars in ``RUN/tensorboard/``
            (needs the ``tensorboard`` extra; see :mod:`qnm_hw.runs.tensorboard`).
    """

    episodes: PosInt = 200
    batch_size: PosInt = 32
    gamma: Prob = 0.95
    epsilon_start: Prob = 1.0
    epsilon_end: Prob = 0.05
    updates_per_step: Annotated[int, Field(ge=0, le=1000)] = 1
    replay_ratio: Annotated[float, Field(ge=0.0, le=100.0)] = 0.0
    eval_every: PosInt = 10
    eval_episodes: PosInt = 1
    checkpoint_every: PosInt = 1
    keep_checkpoints: Annotated[int, Field(ge=1, le=100_000)] = 2
    tensorboard: bool = False

    def batch_for(self, n_agents: int) -> int:
        """Minibatch rows per update of a learner storing one transition per agent and step.

        ``batch_size``, or with a ``replay_ratio`` the rows that draw ``replay_ratio`` per
        agent and step over the step's updates, ``ceil(replay_ratio * n_agents /
        updates_per_step)``, if that is more (so a small fleet keeps ``batch_size``).
        """
        if self.replay_ratio <= 0 or self.updates_per_step == 0:
            return self.batch_size
        # round() first: 3.2 * 10 is 32.000000000000004 in binary, and asks for 32 rows.
        rows = math.ceil(round(self.replay_ratio * n_agents / self.updates_per_step, 9))
        return max(self.batch_size, rows)


class SafetySection(SharedSection):
    """The safety constraint and the layers every algorithm may have (the hybrid's extend it).

    Attributes:
        delta: Maximum average violation rate.
        lagrange_lr: Step size of the multiplier update.
        lagrange_max: Clamp of the multiplier.
        shield: Replace an action the observation shows unsafe (a move into an adjacent
            obstacle, no-fly cell or UAV, a move ending faster than v_safe, or an evade
            that may repeat such a move) by the best-ranked safe one
            (:func:`qnm_hw.safety.shield.unsafe_actions`).
        shield_penalty: Reward taken off the vetoed action's learning transition (the
            collision penalty's weight by default: the shield predicted a violation).
    """

    table: ClassVar[str] = "safety"
    delta: Prob = 0.02
    lagrange_lr: Annotated[float, Field(ge=0.0, le=100.0)] = 0.05
    lagrange_max: Annotated[float, Field(ge=0.0, le=1e6)] = 10.0
    shield: bool = True
    shield_penalty: Annotated[float, Field(ge=0.0, le=1000.0)] = 5.0


#: The shared tables by name: their registered models validate and write them.
SHARED_TABLES: dict[str, type[SharedSection]] = {
    section.table: section for section in (QuantumSection, NeuroSection, SafetySection)
}


class RunConfig(Section):
    """A whole run: what to train, where, and how.

    Attributes:
        preset: The preset this config started from.
        algo: Algorithm name (``hybrid``, ``prior``, ``random``, baselines...).
        seed: Master seed: environment, networks, sampling.
        out: Run directory; unset, a run picks a fresh ``runs/ALGO-QUANTUM-NEURO-sSEED-TIME``
            (:func:`qnm_hw.runs.with_run_dir`), so a second run never collides with the first.
    """

    preset: Literal["demo", "paper", "custom"] = "custom"
    algo: AlgoName = "hybrid"
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0
    out: str | None = None
    env: EnvConfig = Field(default_factory=EnvConfig)
    # The shared tables, each validated and written by its registered model (the hybrid's,
    # :mod:`qnm_hw.hybrid.config`), which is a subclass of the type named here.
    quantum: SerializeAsAny[QuantumSection] = Field(
        default_factory=lambda: QuantumSection.registered_model()()
    )
    neuro: SerializeAsAny[NeuroSection] = Field(
        default_factory=lambda: NeuroSection.registered_model()()
    )
    train: TrainConfig = Field(default_factory=TrainConfig)
    safety: SerializeAsAny[SafetySection] = Field(
        default_factory=lambda: SafetySection.registered_model()()
    )
    #: Each algorithm's own settings, ``[algorithms.NAME]``, checked against the model the
    #: algorithm declares next to its code (``Algorithm.Config``) before a run starts.
    algorithms: dict[AlgoName, dict[str, Any]] = Field(default_factory=dict)

    @pydantic.field_validator("quantum", "neuro", "safety", mode="before")
    @classmethod
    def _by_registered_model(cls, value: Any, info: pydantic.ValidationInfo) -> Any:
        # The finite check first, as for every field (this validator runs before Section's).
        model = SHARED_TABLES[str(info.field_name)].registered_model()
        return value if isinstance(value, model) else model.model_validate(check_finite(value))

    def updated(self, tables: dict[str, Any]) -> RunConfig:
        """This config with ``tables`` merged in key by key, validated again (a new config).

        The one way to derive a config (another backend, other episodes, safety off) instead
        of dumping, editing and reloading a dict.

        Raises:
            ConfigError: the result is not a valid run config.
        """
        return load_config(
            preset=None, overrides=merge_tables(self.model_dump(mode="json"), tables)
        )

    def with_backends(self, quantum: str | None = None, neuro: str | None = None) -> RunConfig:
        """This config on other backend profiles (None: keep that side's)."""
        tables: dict[str, Any] = {}
        if quantum is not None:
            tables["quantum"] = {"backend": quantum}
        if neuro is not None:
            tables["neuro"] = {"backend": neuro}
        return self.updated(tables)

    def to_toml(self) -> str:
        """The resolved config as TOML text (loads back to an equal config)."""
        # TOML has no null: an unset ``out`` is left out and loads back unset.
        return tomli_w.dumps(self.model_dump(mode="json", exclude_none=True))


def merge_tables(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``override``'s keys, nested tables merged key by key (a new dict)."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_tables(out[key], value)
        else:
            out[key] = value
    return out


_merge = merge_tables


def dotted_overrides(pairs: list[str] | tuple[str, ...]) -> dict[str, Any]:
    """``["neuro.lr=0.003", "env.options.tree_density=0.05"]`` -> a nested override table.

    Each value is read as a TOML value (``3``, ``0.5``, ``true``, ``"text"``, ``[1, 2]``); a
    bare word that is not one (``aer-noisy``) is taken as a string. Later pairs win.

    Raises:
        ConfigError: a pair that is not ``SECTION.KEY=VALUE`` (or ``KEY=VALUE``).
    """
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        parts = key.strip().split(".")
        if not sep or not all(p.strip() for p in parts):
            raise ConfigError(
                f"--set expects SECTION.KEY=VALUE (e.g. neuro.lr=0.003), got {pair!r}"
            )
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        except RecursionError:
            value = None  # nested too deeply: refused below
        if value is None or len(parts) + depth(value) > PARSE_DEPTH:
            raise ConfigError(f"--set {key.strip()[:64]}: nested too deeply to be a setting")
        nested: Any = value
        for part in reversed(parts):
            nested = {part.strip(): nested}
        out = _merge(out, nested)
    return out


def _parse_toml(text: str, where: str) -> dict[str, Any]:
    return loads_toml(text, where, ConfigError)


def preset_dict(name: str) -> dict[str, Any]:
    """The raw table of a shipped preset."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    text = (resources.files("qnm_hw") / "presets" / f"{name}.toml").read_text(encoding="utf-8")
    return _parse_toml(text, f"preset {name}")


def read_config_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a run-config TOML file into a raw table (not yet validated)."""
    path = Path(path)
    text = read_text_regular(path, MAX_CONFIG_BYTES, "config file", ConfigError)
    return _parse_toml(text, str(path))


#: Keys a config of an earlier version may hold, and what replaced them.
REMOVED_KEYS: dict[tuple[str, str], str] = {
    ("safety", "entropy_threshold"): (
        "the flat-plan failover is a G-test against a uniform draw over the feasible plans, "
        "its level safety.flat_plan_alpha (default 0.01)"
    ),
}


def load_config(
    preset: str | None = None,
    config_file: str | os.PathLike[str] | None = None,
    overrides: dict[str, Any] | None = None,
) -> RunConfig:
    """Resolve a run config: preset < config file < overrides, then validate.

    Args:
        preset: ``demo`` or ``paper``; default ``demo`` unless the file names its own preset.
        config_file: A TOML run config; its ``preset`` key, if any, picks the base preset.
        overrides: Nested table of flag values, e.g. ``{"quantum": {"backend": "aer-noisy"}}``.

    Raises:
        ConfigError: one line naming the bad key and what is allowed.
    """
    file_data = read_config_file(config_file) if config_file is not None else {}
    if not isinstance(file_data.get("preset", "custom"), str):
        raise ConfigError(f"{config_file}: preset must be a string")
    base_name = preset or file_data.get("preset")
    if base_name in (None, "custom"):
        base_name = "demo"
    data = _merge(preset_dict(base_name), file_data)
    data = _merge(data, overrides or {})
    data.setdefault("preset", base_name)
    if config_file is not None and "preset" not in file_data and preset is None:
        data["preset"] = "custom" if file_data else base_name
    where = str(config_file) if config_file is not None else f"preset {base_name}"
    if "baselines" in data:
        raise ConfigError(
            f"{where}: [baselines.NAME] tables are now [algorithms.NAME], one per algorithm under "
            "its registered name (e.g. [algorithms.vdn-snn]); rename them"
        )
    for (table, key), why in REMOVED_KEYS.items():
        if isinstance(data.get(table), dict) and key in data[table]:
            raise ConfigError(f"{where}: {table}.{key} was removed: {why}; delete the key")
    return validate_model(RunConfig, data, where)


def save_config(config: RunConfig, path: str | os.PathLike[str]) -> Path:
    """Write the resolved config atomically as TOML."""
    return write_bytes_atomic(path, config.to_toml().encode("utf-8"))


def attribute_docs(model: type) -> dict[str, str]:
    """``{field: description}`` from the Google-style ``Attributes:`` blocks of its docstrings.

    A subclass's block comes after its bases' (a model extending a shared table documents only
    its own keys).
    """
    docs: dict[str, str] = {}
    for cls in reversed(model.__mro__):
        doc = cls.__dict__.get("__doc__")
        if doc and cls not in (object, pydantic.BaseModel):
            docs.update(_own_attribute_docs(doc))
    return docs


def _own_attribute_docs(docstring: str) -> dict[str, str]:
    doc = inspect.cleandoc(docstring)
    block = doc.split("Attributes:", 1)[1] if "Attributes:" in doc else ""
    docs: dict[str, str] = {}
    name = None
    for line in block.splitlines():
        if line and not line.startswith(" "):
            break  # the next section of the docstring
        m = re.match(r"^    (\w+): (.*)$", line)
        if m:
            name, docs[m.group(1)] = m.group(1), m.group(2).strip()
        elif name is not None and line.strip():
            docs[name] += " " + line.strip()
    return docs


def commented_toml(config: RunConfig) -> str:
    """:meth:`RunConfig.to_toml` with each key's description as a comment above it.

    The descriptions are the config models' own docstrings; the text loads back to the same
    config (comments only).
    """
    tables = {"": attribute_docs(RunConfig)}
    for name, info in RunConfig.model_fields.items():
        model = SHARED_TABLES[name].registered_model() if name in SHARED_TABLES else info.annotation
        if isinstance(model, type) and issubclass(model, Section):
            tables[name] = attribute_docs(model)
    lines, table = [], ""
    for line in config.to_toml().splitlines():
        header = re.match(r"^\[([^\]]+)\]$", line)
        key = re.match(r"^([A-Za-z0-9_-]+) = ", line)
        if header:
            table = header.group(1)
        elif key and tables.get(table, {}).get(key.group(1)):
            text = re.sub(r"``([^`]*)``", r"\1", tables[table][key.group(1)])
            lines += [f"# {chunk}" for chunk in textwrap.wrap(text, 96)]
        lines.append(line)
    return "\n".join(lines) + "\n"
