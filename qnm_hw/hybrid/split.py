"""The observation split: which observation fields the spiking network and the planner read.

``[quantum] observation = "full"`` (the default, and every committed result): both modules read
the whole observation, as before this setting existed. ``"split"`` (issue 33, item 4: the
paper's layered structure, the quantum module plans from mission-level information and the
neuromorphic one reacts) gives each module its own fields:

**The network (reactive)**, :data:`NETWORK_FIELDS`, then the plan features:

* ``obstacle_proximity``, ``nofly_proximity``: what it must not fly into, this step; the guard
  reads them (and ``velocity``) as inputs.
* ``agent_proximity``: the other UAVs within sensor range, for collision avoidance (shared:
  the planner reads it too, as its only view of the team; see below).
* ``depth``: the height above the surface below, for not descending into canopy or ground.
* ``velocity``, ``landed``, ``energy``: its own motion state (the speed rule, take-off, when to
  land).
* ``position``: to execute the plan's altitude band the network must know its height (shared:
  the planner needs the height to choose the band).

It loses ``time``, ``temperature``, ``temperature_gradient``, ``coverage_local``,
``target_direction``, ``target_distance`` and ``in_target`` (14 of 41 values): where to go comes
to it only through the plan features. Width: 27 observation values + 4 plan features = 31
network inputs (45 unsplit).

**The planner (mission)**, :data:`PLANNER_FIELDS`: its plan costs, and so its circuit's
angles, its prior and its classical optimiser, are :func:`~qnm_hw.hybrid.plans.plan_costs`
evaluated on :meth:`ObservationSplit.planner_view`, the observation with every other field set
to 0 (0 is "nothing sensed" for a proximity and "at rest" for a velocity, so the one cost
formula applies unchanged):

* ``target_direction`` (the target term, and the altitude preference's z part) and
  ``coverage_local`` (the coverage term): where the mission's value lies.
* ``agent_proximity``: the other agents, its one team-level input; in the cost it is the
  planner's whole view of danger along a plan (a heading into nearby teammates is one into
  cells they are covering, and the caution bit follows them).
* ``position``: the current height the altitude bands are scored against.
* ``time``, ``temperature``, ``temperature_gradient``, ``target_distance``, ``in_target``: the
  rest of the mission fields; the network does not see them, and the plan cost has no term for
  them, so no module reads them in the split (the forest's reward does not depend on the
  temperature: its hot spots are drawn independently of the target zones,
  :mod:`qnm_hw.env.world`).

It loses ``obstacle_proximity``, ``nofly_proximity``, ``depth``, ``velocity`` (the cost's speed
term is 0), ``landed`` and ``energy`` as decision inputs. **Feasibility (the amplitude mask) stays
on the full observation**: it is the hard safety layer, not a decision input, and it must see
the obstacles and no-fly zones (:func:`~qnm_hw.hybrid.plans.plan_risk`). So a plan into an
adjacent tree is still masked, but the planner's preference among the feasible plans cannot
depend on the trees. Likewise the shield, the rule-based action prior (the fusion's tie-breaker,
the failover target and the demonstrator), the plan's motor suggestion
(:func:`~qnm_hw.hybrid.fusion.plan_actions`: position and proximities, the network's fields)
and the REINFORCE baseline (a training-time critic) read the full observation: they are
safety layers, fallbacks or training aids, not the two modules the split is about.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from qnm_hw.core.errors import ValidationError
from qnm_hw.env.layout import OBS_DIM, OBS_FIELDS, field_indices
from qnm_hw.hybrid.plans import PLAN_FEATURE_DIM, plan_features

ObservationMode = Literal["full", "split"]
OBSERVATION_MODES: tuple[str, ...] = ("full", "split")
#: The reactive fields the network reads in the split (see the module docstring).
NETWORK_FIELDS: tuple[str, ...] = (
    "position",
    "velocity",
    "landed",
    "energy",
    "obstacle_proximity",
    "nofly_proximity",
    "agent_proximity",
    "depth",
)
#: The mission fields the planner reads in the split (see the module docstring).
PLANNER_FIELDS: tuple[str, ...] = (
    "position",
    "time",
    "agent_proximity",
    "temperature",
    "temperature_gradient",
    "coverage_local",
    "target_direction",
    "target_distance",
    "in_target",
)
#: What the feasibility mask reads (:func:`~qnm_hw.hybrid.plans.plan_risk`), in either mode.
FEASIBILITY_FIELDS: tuple[str, ...] = (
    "position",
    "obstacle_proximity",
    "nofly_proximity",
    "agent_proximity",
)
_ALL = tuple(name for name, _, _ in OBS_FIELDS)


@dataclass(frozen=True)
class ObservationSplit:
    """Which fields each module reads: the network's inputs and the planner's view.

    Attributes:
        mode: ``full`` or ``split``.
        network_fields: The observation fields of the network's inputs (OBS_FIELDS order).
        planner_fields: The fields the planner's costs are computed from.
    """

    mode: ObservationMode
    network_fields: tuple[str, ...]
    planner_fields: tuple[str, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "_net_idx", field_indices(self.network_fields))
        keep = np.zeros(OBS_DIM, dtype=bool)
        keep[field_indices(self.planner_fields)] = True
        object.__setattr__(self, "_planner_keep", keep)

    @property
    def n_network_inputs(self) -> int:
        """The network's input width: its observation values, then the plan features."""
        return len(self._net_idx) + PLAN_FEATURE_DIM

    def network_observation(self, obs: np.ndarray) -> np.ndarray:
        """The network's fields of ``obs [m, OBS_DIM]`` (``full``: ``obs`` itself)."""
        return obs if self.mode == "full" else np.asarray(obs)[:, self._net_idx]

    def network_observation_tensor(self, obs: torch.Tensor) -> torch.Tensor:
        """:meth:`network_observation` of a tensor ``[..., OBS_DIM]`` (differentiable)."""
        if self.mode == "full":
            return obs
        return obs.index_select(-1, torch.from_numpy(np.asarray(self._net_idx, dtype=np.int64)))

    def network_inputs(self, obs: np.ndarray, z: np.ndarray) -> np.ndarray:
        """float32 ``[m, n_network_inputs]``: the network's fields, then ``plan_features(z)``."""
        return np.concatenate([self.network_observation(obs), plan_features(z)], axis=1).astype(
            np.float32
        )

    def planner_view(self, obs: np.ndarray) -> np.ndarray:
        """``obs`` with every field outside ``planner_fields`` set to 0 (``full``: ``obs``)."""
        if self.mode == "full":
            return obs
        return np.where(self._planner_keep, np.asarray(obs, dtype=np.float64), 0.0)

    def reads(self) -> dict[str, object]:
        """What each module reads, as plain data (a bundle's manifest records it)."""
        return {
            "mode": self.mode,
            "network": list(self.network_fields),
            "network_plan_features": PLAN_FEATURE_DIM,
            "planner_cost": list(self.planner_fields),
            "planner_feasibility": list(FEASIBILITY_FIELDS),
        }


def observation_split(mode: str) -> ObservationSplit:
    """The split of ``[quantum] observation`` (``full`` or ``split``).

    Raises:
        ValidationError: another mode.
    """
    if mode == "full":
        return ObservationSplit("full", _ALL, _ALL)
    if mode == "split":
        return ObservationSplit("split", NETWORK_FIELDS, PLANNER_FIELDS)
    raise ValidationError(
        f"observation must be one of {', '.join(OBSERVATION_MODES)}, got {mode!r}"
    )
