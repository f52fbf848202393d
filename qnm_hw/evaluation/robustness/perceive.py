"""What a perturbed policy perceives, and its nominal twin beside it (a run_episode hook).

:class:`RobustPerception` is the :class:`~qnm_hw.runs.driver.Perception` of a perturbed
evaluation episode. It passes the environment's true observations through the condition's
observation perturbations, in the order composed, each drawing from its own stream (seeded by
the perturbation's seed, its kind and the episode's seed), so composing never changes what
one of them draws. Rows of agents that are gone stay the environment's zeros.

Beside it, a *twin*, a second instance of the policy restored from the same checkpoint and
run on the nominal backends, decides on the true observations of the same states. Policy
Deviation per agent-step is the total-variation distance between the two decisions'
distributions: for a deterministic policy (a
:class:`~qnm_hw.algorithms.base.DifferentiablePolicy`, which every policy but
random is), the indicator that the decisions differ, so its mean is the disagreement rate;
for the others ``0.5 sum |pi - pi'|`` of the action distributions they report.
"""

from __future__ import annotations

import abc
from typing import Any

import numpy as np

from qnm_hw.algorithms.base import ActResult, Algorithm, DifferentiablePolicy
from qnm_hw.env.layout import OBS_DIM, OBS_LAYOUT
from qnm_hw.env.sensing import observation_bounds
from qnm_hw.evaluation.robustness.attack import attack
from qnm_hw.evaluation.robustness.perturbations import (
    Adversarial,
    ObsDropout,
    ObsNoise,
    ObsStale,
    PerturbationBase,
)
from qnm_hw.runs.driver import Perception

LOW, HIGH = observation_bounds()
#: Each element's range (the unit of noise and of the adversary's budget).
RANGE = HIGH - LOW
#: Fields whose elements are separate sensors (rays): they drop one by one.
RAY_FIELDS = ("obstacle_proximity", "nofly_proximity", "agent_proximity")
#: What a dropped element reads: 0 (nothing sensed), save ``target_distance``'s "none", 1.
NOTHING = np.zeros(OBS_DIM, dtype=np.float32)
NOTHING[OBS_LAYOUT["target_distance"]] = 1.0


def field_mask(fields: tuple[str, ...]) -> np.ndarray:
    """Bool ``[OBS_DIM]``: the elements of ``fields`` (empty: every element)."""
    mask = np.zeros(OBS_DIM, dtype=bool)
    for name in fields or tuple(OBS_LAYOUT):
        mask[OBS_LAYOUT[name]] = True
    return mask


def dropout_units(fields: tuple[str, ...]) -> list[np.ndarray]:
    """The sensors that drop together: each ray of a proximity field, each other field whole."""
    units = []
    for name in fields or tuple(OBS_LAYOUT):
        idx = np.arange(OBS_DIM)[OBS_LAYOUT[name]]
        units.extend([idx[i : i + 1] for i in range(len(idx))] if name in RAY_FIELDS else [idx])
    return units


class ObservationOp(abc.ABC):
    """One observation perturbation of an episode (state such as a held reading included)."""

    def begin(self, obs: np.ndarray) -> None:  # noqa: B027 - most ops hold no state
        """A new episode starts with ``obs``."""

    @abc.abstractmethod
    def apply(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The observations ``[n, d]`` as perturbed (a new array)."""


class GaussianNoise(ObservationOp):
    """``obs + N(0, (strength x range)^2)`` on the chosen fields, clipped to the bounds."""

    def __init__(self, p: ObsNoise) -> None:
        self.sigma = (p.strength * RANGE * field_mask(p.fields)).astype(np.float32)

    def apply(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One draw for every element, every step (the stream never depends on the state)."""
        noisy = obs + rng.standard_normal(obs.shape).astype(np.float32) * self.sigma
        return np.clip(noisy, LOW, HIGH)


class Dropout(ObservationOp):
    """Each sensor (:func:`dropout_units`) reads :data:`NOTHING` with probability p."""

    def __init__(self, p: ObsDropout) -> None:
        self.p = p.strength
        self.units = dropout_units(p.fields)

    def apply(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One draw per agent and sensor, every step."""
        out = obs.copy()
        dropped = rng.random((obs.shape[0], len(self.units))) < self.p
        for u, idx in enumerate(self.units):
            rows = dropped[:, u]
            out[np.ix_(rows, idx)] = NOTHING[idx]
        return out


class Stale(ObservationOp):
    """Sample and hold: a reading is used for ``k`` further steps, then the next is taken."""

    def __init__(self, p: ObsStale) -> None:
        self.k = int(p.strength)

    def begin(self, obs: np.ndarray) -> None:
        """The episode's first reading is the held one."""
        self.held, self.age = obs.copy(), 0

    def apply(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The held reading while it is younger than k steps, else the new one."""
        if self.age < self.k:
            self.age += 1
        else:
            self.held, self.age = obs.copy(), 0
        return self.held.copy()


class Adversary(ObservationOp):
    """The bounded worst case against ``policy``'s decision (:mod:`.attack`)."""

    def __init__(self, p: Adversarial, policy: DifferentiablePolicy) -> None:
        self.p, self.policy = p, policy
        self.radius = (p.strength * RANGE * field_mask(p.fields)).astype(np.float32)

    def apply(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """PGD (or the black-box search) on this step's observations."""
        p = self.p
        return attack(self.policy, obs, self.radius, steps=p.steps, queries=p.queries, rng=rng)


def observation_op(p: PerturbationBase, policy: DifferentiablePolicy | None) -> ObservationOp:
    """The op of an observation perturbation (the adversary needs the policy's scores)."""
    if isinstance(p, ObsNoise):
        return GaussianNoise(p)
    if isinstance(p, ObsDropout):
        return Dropout(p)
    if isinstance(p, ObsStale):
        return Stale(p)
    if isinstance(p, Adversarial):
        assert policy is not None, "an attack needs a DifferentiablePolicy (checked before)"
        return Adversary(p, policy)
    raise TypeError(f"{p.kind} does not perturb observations")


class RobustPerception(Perception):
    """A condition's observation ops and the nominal twin, for one evaluation.

    Args:
        perturbations: The condition's observation perturbations, in the order they apply.
        policy: The evaluated policy's scores (for the adversary), or None.
        twin: The nominal twin (restored from the same checkpoint, nominal backends).
        deterministic: The policy decides deterministically in evaluation (deviation is the
            disagreement of the decisions).
        episode: The episode index handed to the twin's ``begin_episode``.
    """

    def __init__(
        self,
        perturbations: list[PerturbationBase],
        policy: DifferentiablePolicy | None,
        twin: Algorithm,
        *,
        deterministic: bool,
        episode: int,
    ) -> None:
        self.perturbations = perturbations
        self.ops = [observation_op(p, policy) for p in perturbations]
        self.twin, self.deterministic, self.episode = twin, deterministic, episode

    def begin(self, obs: np.ndarray, seed: int) -> np.ndarray:
        """Seed every op's stream from the episode seed, reset the twin and the tallies."""
        self.rngs = [np.random.default_rng([p.seed, p.stream(), seed]) for p in self.perturbations]
        for op in self.ops:
            op.begin(obs)
        self.twin.begin_episode(obs, explore=False, episode=self.episode)
        self.deviation: list[np.ndarray] = []
        self.disagree: list[np.ndarray] = []
        self.tv: list[np.ndarray] = []
        return self._chain(obs, np.ones(len(obs), dtype=bool))

    def perceive(self, obs: np.ndarray, alive: np.ndarray) -> np.ndarray:
        """The true observations through every op, in order."""
        return self._chain(obs, alive)

    def _chain(self, obs: np.ndarray, alive: np.ndarray) -> np.ndarray:
        out = obs
        for op, rng in zip(self.ops, self.rngs, strict=True):
            out = op.apply(out, rng)
        out = np.array(out, dtype=np.float32)
        out[~alive] = obs[~alive]
        return out

    def decided(self, obs: np.ndarray, alive: np.ndarray, res: ActResult) -> None:
        """The twin decides on the true observations; the two decisions are compared."""
        ref = self.twin.act(obs, explore=False)
        differ = (np.asarray(ref.actions) != np.asarray(res.actions)).astype(np.float64)
        tv = 0.5 * np.abs(np.asarray(ref.action_probs) - np.asarray(res.action_probs)).sum(1)
        self.disagree.append(differ[alive])
        self.tv.append(tv[alive])
        self.deviation.append(differ[alive] if self.deterministic else tv[alive])

    def metrics(self, env: Any) -> dict[str, float]:
        """Policy Deviation, its two readings, and the transition disturbances counted."""
        em = env.episode_metrics()
        return {
            "policy_deviation": float(np.concatenate(self.deviation).mean()),
            "decision_disagreement": float(np.concatenate(self.disagree).mean()),
            "policy_tv": float(np.concatenate(self.tv).mean()),
            "actuator_slips": float(em["actuator_slips"]),
            "wind_drifts": float(em["wind_drifts"]),
        }
