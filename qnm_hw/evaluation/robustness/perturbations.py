"""Perturbations as typed settings: one model per kind, a strength and a seed each.

Every kind is a pydantic model (unknown keys refused, numbers bounded and finite), and the
kinds are one discriminated union, :data:`Perturbation`, keyed by ``kind``: the union is the
registry (:data:`KINDS` is read off it), so a kind is added by adding its model to the union.

What a kind perturbs (``target``) decides how the evaluation applies it, the same way for
every algorithm:

* ``observation``: what the policy is given (:mod:`~qnm_hw.evaluation.robustness.perceive`);
  the environment, its rewards and its safety costs stay the true ones;
* ``transition``: the environment's own dynamics, through its options
  (:class:`~qnm_hw.env.config.ForestConfig`: ``actuator_noise``, ``wind``,
  ``obstacle_speed``);
* ``quantum`` / ``neuromorphic``: the backend the policy executes on, through a profile of the
  real backend or of the fault-injection kit (:mod:`~qnm_hw.evaluation.robustness.hardware`),
  so retries, failover and mitigation run as they would on a device.

A :class:`Condition` is one or more perturbations applied together (composition); a
:class:`Sweep` is a list of conditions that differ in strength only (one curve of the figure).
Both come from the command line's SPEC syntax (:func:`parse_spec`)::

    KIND:S1[,S2...][:KEY=VALUE...][+KIND:...]

``obs-noise:0.05,0.1,0.2`` is a sweep of three strengths; ``adversarial:0.05:steps=1`` is FGSM;
``obs-dropout:0.2:fields=obstacle_proximity/agent_proximity`` drops two fields' rays only;
``obs-noise:0.1+actuator-noise:0.1`` applies both at once (terms of a composition give one
strength each, or the same number of strengths, taken in step).
"""

from __future__ import annotations

import math
import re
import zlib
from typing import Annotated, Any, ClassVar, Literal, Union, get_args

import pydantic
from pydantic import Field

from qnm_hw.core.errors import ConfigError
from qnm_hw.core.registry import validate_model
from qnm_hw.env.config import WIND_DIRECTIONS
from qnm_hw.env.layout import OBS_LAYOUT

#: Largest strength any kind accepts (each kind bounds its own further).
MAX_STRENGTH = 1e6
Seed = Annotated[int, Field(ge=0, le=2**63 - 1)]
Fields = tuple[str, ...]


class PerturbationBase(pydantic.BaseModel):
    """Common settings of every kind.

    Attributes:
        kind: The kind's name (the union's discriminator).
        strength: How strong, in the kind's ``unit`` (``nominal``: no perturbation).
        seed: Seed of the perturbation's own random stream, mixed with each episode's seed, so
            the same seed repeats the same perturbation and the policy's own streams are
            untouched.
    """

    model_config = pydantic.ConfigDict(extra="forbid", frozen=True)

    #: What it perturbs: observation, transition, quantum or neuromorphic.
    target: ClassVar[str]
    #: What the strength measures (the figure's axis label).
    unit: ClassVar[str]
    #: The strength at which nothing is perturbed.
    nominal: ClassVar[float] = 0.0
    #: Largest strength.
    maximum: ClassVar[float] = MAX_STRENGTH
    #: Whether the strength counts something (steps, cells, calls).
    integer: ClassVar[bool] = False

    kind: str
    strength: Annotated[float, Field(ge=0.0, le=MAX_STRENGTH, allow_inf_nan=False)]
    seed: Seed = 0

    @pydantic.field_validator("strength")
    @classmethod
    def _in_range(cls, value: float) -> float:
        if value > cls.maximum:
            raise ValueError(f"must be at most {cls.maximum:g} ({cls.unit})")
        if cls.integer and value != int(value):
            raise ValueError(f"must be a whole number ({cls.unit})")
        return value

    @property
    def label(self) -> str:
        """``kind:strength``, with the options that differ from their defaults."""
        return f"{self.kind}:{self.strength:g}{self.options_text()}"

    def options_text(self) -> str:
        """The non-default options as the SPEC syntax writes them (``:key=value``)."""
        out = []
        for name, info in type(self).model_fields.items():
            if name in ("kind", "strength"):
                continue
            value = getattr(self, name)
            if value != info.default:
                text = "/".join(value) if isinstance(value, tuple) else str(value)
                out.append(f":{name}={text}")
        return "".join(out)

    def stream(self) -> int:
        """A stable number per kind, mixed into the seed (two kinds never share a stream)."""
        return zlib.crc32(self.kind.encode())

    @property
    def is_nominal(self) -> bool:
        """Whether it perturbs nothing at this strength."""
        return self.strength == self.nominal


class _OnFields(PerturbationBase):
    """A kind that acts on some observation fields (``fields``; empty: all of them)."""

    fields: Fields = ()

    @pydantic.field_validator("fields")
    @classmethod
    def _known(cls, value: Fields) -> Fields:
        unknown = [f for f in value if f not in OBS_LAYOUT]
        if unknown:
            raise ValueError(
                f"unknown observation field(s) {unknown}; known: {', '.join(OBS_LAYOUT)}"
            )
        return value


class ObsNoise(_OnFields):
    """Gaussian noise on the observation, sigma = strength x each field's range, clipped to it.

    Attributes:
        fields: Observation fields perturbed (empty: all).
    """

    target = "observation"
    unit = "sigma / field range"
    kind: Literal["obs-noise"] = "obs-noise"


class ObsDropout(_OnFields):
    """Sensor dropout: each ray and each other field reads "nothing" with this probability.

    "Nothing": 0 (no obstacle, no-fly zone or agent within range; a zero reading), except
    ``target_distance``, whose "none" is 1. A proximity field's six rays drop one by one.

    Attributes:
        fields: Observation fields that may drop (empty: all).
    """

    target = "observation"
    unit = "probability"
    maximum = 1.0
    kind: Literal["obs-dropout"] = "obs-dropout"


class ObsStale(PerturbationBase):
    """Stale observations: each reading is held for this many further steps (sample and hold)."""

    target = "observation"
    unit = "steps held"
    integer = True
    maximum = 10_000
    kind: Literal["obs-stale"] = "obs-stale"


class Adversarial(_OnFields):
    """A worst-case observation within an L-infinity ball against the policy's own decision.

    The ball's radius is strength x each field's range (the observation stays within its
    bounds). Gradient policies (:class:`~qnm_hw.algorithms.base.DifferentiablePolicy` with
    gradients) get PGD of ``steps`` signed-gradient steps (``steps=1``: FGSM) on the
    log-softmax score of the decision they take on the true observation; the others a random
    search of ``queries`` corners of the same ball.

    Attributes:
        steps: PGD steps (1: FGSM).
        queries: Candidates of the black-box search.
        fields: Observation fields the adversary may change (empty: all).
    """

    target = "observation"
    unit = "epsilon / field range"
    maximum = 1.0
    kind: Literal["adversarial"] = "adversarial"
    steps: Annotated[int, Field(ge=1, le=1000)] = 10
    queries: Annotated[int, Field(ge=1, le=100_000)] = 64


class ActuatorNoise(PerturbationBase):
    """The executed action differs from the chosen one with this probability (uniformly)."""

    target = "transition"
    unit = "probability"
    maximum = 1.0
    kind: Literal["actuator-noise"] = "actuator-noise"


class Wind(PerturbationBase):
    """Gusts: an airborne agent is pushed one cell downwind with this probability per step.

    Attributes:
        direction: ``x+``, ``x-``, ``y+``, ``y-`` or ``random`` (one per episode).
    """

    target = "transition"
    unit = "probability"
    maximum = 1.0
    kind: Literal["wind"] = "wind"
    direction: Literal[WIND_DIRECTIONS] = "random"  # type: ignore[valid-type]


class FastObstacles(PerturbationBase):
    """Dynamic obstacles move this many more cells per step (the paper's forest: 1)."""

    target = "transition"
    unit = "extra cells per step"
    integer = True
    maximum = 15
    kind: Literal["fast-obstacles"] = "fast-obstacles"


class QuantumNoise(PerturbationBase):
    """The quantum device's calibrated errors times the strength, without recalibration."""

    target = "quantum"
    unit = "x calibrated errors"
    nominal = 1.0
    maximum = 100.0
    kind: Literal["quantum-noise"] = "quantum-noise"

    @pydantic.field_validator("strength")
    @classmethod
    def _positive(cls, value: float) -> float:
        if value <= 0:
            raise ValueError("must be > 0 (1 = the calibrated errors)")
        return value


class ReadoutDrift(PerturbationBase):
    """Each readout flip probability raised by the strength, without recalibration."""

    target = "quantum"
    unit = "added flip probability"
    maximum = 0.5
    kind: Literal["readout-drift"] = "readout-drift"


class QuantumOutage(PerturbationBase):
    """The quantum backend refuses this many consecutive calls out of every ``period``.

    Attributes:
        period: Calls per outage cycle (a call is one request, a retry included; the hybrid
            asks once per replan, every ``[quantum] replan_every`` steps).
    """

    target = "quantum"
    unit = "calls refused per period"
    integer = True
    maximum = 1_000_000
    kind: Literal["quantum-outage"] = "quantum-outage"
    period: Annotated[int, Field(ge=1, le=1_000_000)] = 10


class WeightNoise(PerturbationBase):
    """Synaptic weight mismatch: every weight times 1 + strength x N(0, 1), fixed per device."""

    target = "neuromorphic"
    unit = "relative SD"
    maximum = 10.0
    kind: Literal["weight-noise"] = "weight-noise"


class NeuronDropout(PerturbationBase):
    """Silent neurons: each hidden and output neuron is dead with this probability."""

    target = "neuromorphic"
    unit = "probability"
    maximum = 1.0
    kind: Literal["neuron-dropout"] = "neuron-dropout"


class TimingJitter(PerturbationBase):
    """Each decision window is read out up to this many steps early or late."""

    target = "neuromorphic"
    unit = "steps"
    integer = True
    maximum = 10_000
    kind: Literal["timing-jitter"] = "timing-jitter"


#: Every kind, one discriminated union (the registry of kinds).
Perturbation = Annotated[
    Union[  # noqa: UP007 - a discriminated union is spelled with Union
        ObsNoise,
        ObsDropout,
        ObsStale,
        Adversarial,
        ActuatorNoise,
        Wind,
        FastObstacles,
        QuantumNoise,
        ReadoutDrift,
        QuantumOutage,
        WeightNoise,
        NeuronDropout,
        TimingJitter,
    ],
    Field(discriminator="kind"),
]
#: Kind name -> model, read off the union.
KINDS: dict[str, type[PerturbationBase]] = {
    get_args(m.model_fields["kind"].annotation)[0]: m for m in get_args(get_args(Perturbation)[0])
}
_ADAPTER = pydantic.TypeAdapter(Perturbation)


def make(data: dict[str, Any], where: str = "perturbation") -> PerturbationBase:
    """A validated perturbation from its table (``{"kind": ..., "strength": ...}``).

    Raises:
        ConfigError: an unknown kind or a bad value (one line).
    """
    kind = data.get("kind")
    if kind not in KINDS:
        raise ConfigError(f"{where}: unknown perturbation kind {kind!r}; known: {', '.join(KINDS)}")
    return validate_model(KINDS[kind], data, f"{where} {kind}")


class Condition(pydantic.BaseModel):
    """Perturbations applied together in one evaluation (at most one of each kind).

    Attributes:
        perturbations: The composed perturbations, in the order the observation ones apply.
    """

    model_config = pydantic.ConfigDict(extra="forbid", frozen=True)

    perturbations: tuple[Perturbation, ...] = Field(min_length=1, max_length=16)

    @pydantic.field_validator("perturbations")
    @classmethod
    def _one_each(cls, value: tuple[PerturbationBase, ...]) -> tuple[PerturbationBase, ...]:
        kinds = [p.kind for p in value]
        if len(set(kinds)) != len(kinds):
            raise ValueError(f"a condition composes each kind once, got {kinds}")
        return value

    @property
    def label(self) -> str:
        """The condition in SPEC syntax."""
        return "+".join(p.label for p in self.perturbations)

    @property
    def strength(self) -> float:
        """The first perturbation's strength (the figure's x)."""
        return self.perturbations[0].strength

    def of(self, target: str) -> list[PerturbationBase]:
        """The composed perturbations that act on ``target``."""
        return [p for p in self.perturbations if p.target == target]


class Sweep(pydantic.BaseModel):
    """Conditions that differ in strength only: one curve of the robustness figure.

    Attributes:
        conditions: In the order given.
    """

    model_config = pydantic.ConfigDict(extra="forbid", frozen=True)

    conditions: tuple[Condition, ...] = Field(min_length=1, max_length=256)

    @property
    def label(self) -> str:
        """The sweep's name: its kinds and their non-default options, without strengths."""
        first = self.conditions[0].perturbations
        return "+".join(f"{p.kind}{p.options_text()}" for p in first)

    @property
    def unit(self) -> str:
        """The unit of the first kind's strength."""
        return type(self.conditions[0].perturbations[0]).unit

    @property
    def nominal(self) -> float:
        """The first kind's nominal strength (where the curve starts from nominal)."""
        return type(self.conditions[0].perturbations[0]).nominal


def _number(text: str, spec: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(
            f"--perturb {spec!r}: strength {text!r} is not a number (write e.g. obs-noise:0.1,0.2)"
        ) from None
    if not math.isfinite(value):
        raise ConfigError(f"--perturb {spec!r}: strength {text!r} must be a finite number")
    return value


def _option(text: str, spec: str) -> tuple[str, Any]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise ConfigError(f"--perturb {spec!r}: option {text!r} must be KEY=VALUE (e.g. seed=3)")
    if key == "fields":
        return key, tuple(v for v in value.split("/") if v)
    return key, value


def _term(text: str, spec: str) -> tuple[str, list[float], dict[str, Any]]:
    """``KIND:S1,S2:KEY=VALUE`` -> (kind, strengths, options)."""
    kind, _, rest = text.strip().partition(":")
    if kind not in KINDS:
        raise ConfigError(
            f"--perturb {spec!r}: unknown perturbation kind {kind!r}; known: {', '.join(KINDS)}"
        )
    parts = rest.split(":") if rest else []
    if not parts or not parts[0]:
        raise ConfigError(
            f"--perturb {spec!r}: {kind} needs strengths, e.g. {kind}:"
            f"{KINDS[kind].nominal + (1 if KINDS[kind].integer else 0.1):g}"
        )
    strengths = [_number(s, spec) for s in parts[0].split(",")]
    return kind, strengths, dict(_option(p, spec) for p in parts[1:])


def parse_spec(spec: str) -> Sweep:
    """A ``--perturb`` SPEC as a :class:`Sweep` (syntax in this module's docstring).

    Raises:
        ConfigError: one line naming what is wrong (an unknown kind or option, a negative,
            NaN or out-of-range strength, terms with unequal numbers of strengths).
    """
    # A '+' joins terms where a kind follows it ("wind:0.2:direction=x+" keeps its own).
    terms = [_term(t, spec) for t in re.split(r"\+(?=[a-z][a-z-]*:)", spec)]
    lengths = {len(s) for _, s, _ in terms} - {1}
    if len(lengths) > 1:
        raise ConfigError(
            f"--perturb {spec!r}: composed terms take one strength or the same number each"
        )
    n = max(len(s) for _, s, _ in terms)
    conditions = []
    for i in range(n):
        items = []
        for kind, strengths, options in terms:
            data = {"kind": kind, "strength": strengths[i if len(strengths) > 1 else 0], **options}
            items.append(make(data, f"--perturb {spec!r}:"))
        kinds = [p.kind for p in items]
        if len(set(kinds)) != len(kinds):
            raise ConfigError(f"--perturb {spec!r}: a composition names each kind once")
        if len({p.seed for p in items if p.target == "neuromorphic"}) > 1:
            raise ConfigError(
                f"--perturb {spec!r}: composed neuromorphic kinds share the device's one fault "
                "stream; give them one seed"
            )
        conditions.append(Condition(perturbations=tuple(items)))
    return Sweep(conditions=tuple(conditions))


#: The sweeps of ``qnm-hw robustness`` without ``--perturb``: every kind, two strengths.
DEFAULT_SPECS = (
    "obs-noise:0.05,0.2",
    "obs-dropout:0.1,0.3",
    "obs-stale:1,3",
    "adversarial:0.02,0.05",
    "actuator-noise:0.1,0.3",
    "wind:0.2,0.5",
    "fast-obstacles:1,2",
    "quantum-noise:2,5",
    "readout-drift:0.05,0.15",
    "quantum-outage:5,10",
    "weight-noise:0.1,0.3",
    "neuron-dropout:0.1,0.3",
    "timing-jitter:2,5",
)
