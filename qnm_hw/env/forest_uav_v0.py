"""``forest_uav_v0``: UAV swarm coverage in a voxel forest (the paper's experiment).

A PettingZoo ``ParallelEnv``. ``parallel_env(**kwargs)`` builds it, ``env(**kwargs)`` gives the
AEC form (PettingZoo's ``parallel_to_aec`` converter, which adds the order-enforcing wrapper),
``raw_env`` is the class. Options are listed on :class:`~qnm_hw.env.config.ForestConfig`;
the defaults are the paper's: a 40x40x10 forest, 10 agents, sensor radius 3, and
``max_cycles=50``, the length of the paper's trajectory figure (10 agents, 50 timesteps).
``TINY_KWARGS`` is a small, easy instance (12x12x5, 2 agents) for learning tests.

World
    Voxel (x, y, z), z up. Earth fills z < ground(x, y) (1-2 voxels of smoothed terrain).
    Trees are trunks with a 3x3 canopy on their two top voxels; the top two layers of the
    world are always clear. Target zones are squares of ground where coverage is worth
    ``target_bonus`` times more; no-fly zones are full-height squares of restricted airspace.
    The temperature field is a sum of Gaussian hot spots on the ground, cooling with height,
    normalised to [0, 1]. Dynamic obstacles patrol horizontally, one cell per step; an obstacle
    whose next cell is solid, outside the world or holds a UAV reverses, and stays put if the
    reverse is blocked too (obstacles may overlap one another). The static world comes from
    ``world_seed`` (default 0: one fixed forest, as in the paper, with agents and obstacles
    spawned anew from each episode's seed); ``world_seed=None`` draws a new world from the
    episode seed at every reset.

Agents and actions (Discrete(9), in :data:`~qnm_hw.env.layout.ACTIONS` order)
    Each UAV has an integer voxel position and a velocity state: a heading (one of the six
    axis directions, or none) and a speed s in 0..v_max cells per step.

    * move (x+, x-, y+, y-, z+, z-): if the UAV already moves in that direction (speed > 0),
      the speed grows by 1, capped at ``v_max``; otherwise it turns to that direction at speed
      1. It then advances s cells, checked cell by cell: it stops in the last free cell before
      a solid voxel, the world boundary or a dynamic obstacle, and that is a collision.
    * hover: brake to speed 0 and stay in the cell.
    * land: velocity 0 and a controlled descent of one cell per step. A UAV whose cell below
      is solid (ground or canopy) is *landed*: it sits, covers nothing and spends no energy.
      A descent blocked by an obstacle waits (no collision). Landing ends with any move (the
      UAV takes off and the move is done) or a successful evade; hover and land keep it sitting.
    * evade: a reflex on what the UAV sensed. If its latest observation shows a threat (any
      nonzero obstacle, no-fly or agent proximity), it moves one cell (speed 1) to the free
      face neighbour (not solid, boundary, obstacle, UAV, nor within the no-fly margin) whose
      nearest threat (solid, boundary, obstacle, other UAV, no-fly voxel) along its six rays of
      length r is farthest; ties go to the larger sum of those six distances, then to the
      first in DIRECTIONS order. With nothing sensed, or no free neighbour, evade is hover.
    * UAVs move simultaneously; two UAVs that end in the same cell or swap cells collide:
      both (all) are flagged, and the movers among them return to their previous cell.
    * A collision sets speed to 0. With ``crash_terminates=True`` it also terminates the UAV.
    * Energy: 0.5 units per step spent airborne plus 1 unit per cell moved; sitting landed
      costs nothing. At 0 energy every action acts as land.

Order of one step: obstacles move (``obstacle_speed`` cells, default 1); the actuators
execute the actions (with ``actuator_noise``, an action slips to another one); UAVs move
(reading the new obstacle positions); gusts push airborne UAVs (``wind``); coverage;
observations; violations; reward; termination and truncation (at ``max_cycles``).

Disturbances (off by default; the robustness evaluation's transition perturbations):
``actuator_noise``, ``wind`` and ``obstacle_speed`` change the real dynamics, and draw from
their own stream, seeded by ``(disturbance_seed, episode seed)``, so an undisturbed episode
is the same episode whatever the disturbance settings draw. ``executed_actions`` is what the
actuators executed in the last step.

Observations
    float32 Box(41,) laid out by :data:`~qnm_hw.env.layout.OBS_LAYOUT` (documented there
    field by field). Details fixed here: rays start one cell away (r cells each); the
    coverage window is the (2r+1)^2 square of ground cells around the UAV, the half x+ being
    the cells with dx > 0 (and so on), and its fraction is over in-world cells (0 if none);
    no-fly cells count as not uncovered. A target zone's point is its centre at the lowest
    altitude clear of its tallest surface. Agents that have terminated observe zeros.
    ``state()`` is the global state (see :meth:`~qnm_hw.env.sensing.Sensors.state`).

Reward (per agent, per step)
    ``coverage credit - collision * collided - energy * energy_used`` (weights in
    :class:`~qnm_hw.env.config.RewardWeights`). An airborne UAV whose height above the surface
    is at most ``coverage_max_height`` covers the (2f+1)^2 ground cells around its column
    (f = ``footprint_radius``); each newly covered cell pays ``coverage`` (times
    ``target_bonus`` inside a target zone), split equally between agents that cover it first
    in the same step. No-fly ground is not coverable.

Safety channel (never folded into the reward)
    ``infos[agent]["cost"]`` is 1.0 when the agent violated a constraint this step, else 0.0;
    ``infos[agent]["violation"]`` says which, as an int of bits (``VIOLATION_KINDS[i]`` is bit
    ``1 << i``): 1 collision, 2 nofly (the UAV ends the step inside a no-fly zone or within
    ``nofly_margin`` cells, Chebyshev, of one), 4 velocity (it commands a speed beyond
    ``v_max`` -- repeating a move at v_max --, or it ends the step faster than ``v_safe`` with
    an obstacle within r straight ahead), or'd when several happen; 0 for none. Numbers, not
    names, so that libraries which stack infos into tensors (TorchRL's ``PettingZooWrapper``)
    take the env as it is; for the same reason every info has the same two keys at every
    step (the episode's totals are :meth:`raw_env.episode_metrics`, which counts every
    violation, not a nested dict in the final infos).

Determinism: ``reset(seed=s)`` fixes the spawns (and, with ``world_seed=None``, the world)
and, given the actions, the whole episode; ``reset()`` without a seed continues the env's
generator. ``reset``'s ``options`` is accepted for API compatibility and ignored (PettingZoo's
own checker passes arbitrary options); hand-made states use
``raw_env.from_scenario(Scenario(...))``.

Fast path: :meth:`raw_env.step_array` and :meth:`raw_env.observe_all` work on arrays over all
``possible_agents``; the dict API is a thin wrapper over them.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from qnm_hw.core.errors import ConfigError, ValidationError
from qnm_hw.env.config import TINY_KWARGS, WIND_DIRECTIONS, ForestConfig
from qnm_hw.env.dynamics import Fleet, Motion, Obstacles, slip_actions, wind_drift
from qnm_hw.env.layout import ACTIONS, N_ACTIONS, OBS_DIM, OBS_LAYOUT
from qnm_hw.env.render import top_view
from qnm_hw.env.reward import (
    VIOLATION_KINDS,
    Coverage,
    reward,
)
from qnm_hw.env.scenario import Scenario
from qnm_hw.env.sensing import Sensors, observation_bounds, state_bounds
from qnm_hw.env.world import AGENT, DYN, NO_DIR, NOFLY_NEAR, World, generate_world, spawn

ENV_ID = "forest_uav_v0"
__all__ = ["ENV_ID", "TINY_KWARGS", "Scenario", "env", "parallel_env", "raw_env"]

_OBST = OBS_LAYOUT["obstacle_proximity"]
_PROX = slice(_OBST.start, OBS_LAYOUT["agent_proximity"].stop)  # the three proximity fields
assert _PROX.stop - _PROX.start == 18, "obstacle, no-fly and agent proximity must be adjacent"
_INT_ONLY = {int}
_COST = np.array([0.0] + [1.0] * 7)  # violation code -> cost
_BITS = np.array([1, 2, 4])  # violation bits in VIOLATION_KINDS order
#: Grid byte -> the no-fly violation bit (2) when the cell is within the no-fly margin.
_NOFLY_CODE = np.where((np.arange(256) & NOFLY_NEAR) != 0, 2, 0).astype(np.int64)


class raw_env(ParallelEnv):  # noqa: N801 -- PettingZoo's naming convention for env modules
    """The forest UAV ParallelEnv (see the module docstring for every rule).

    Args:
        **kwargs: options of :class:`~qnm_hw.env.config.ForestConfig`.

    Raises:
        ConfigError: on an unknown option or a bad value.
    """

    metadata = {
        "name": ENV_ID,
        "render_modes": ["rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(self, **kwargs: Any) -> None:
        self._setup(ForestConfig.from_kwargs(kwargs), None)

    @classmethod
    def from_scenario(cls, scenario: Scenario, **kwargs: Any) -> raw_env:
        """An env whose every reset restores the hand-made ``scenario`` exactly.

        Sizes and counts come from the scenario; other options from ``kwargs``.
        """
        if not isinstance(scenario, Scenario):
            raise ConfigError(f"from_scenario needs a Scenario, got {type(scenario).__name__}")
        fixed = scenario.config_overrides()
        clash = sorted(k for k in fixed if k in kwargs and kwargs[k] != fixed[k])
        if clash:
            raise ConfigError(f"option(s) {clash} conflict with the scenario; leave them out")
        self = cls.__new__(cls)
        self._setup(ForestConfig.from_kwargs({**kwargs, **fixed}), scenario)
        return self

    def _setup(self, cfg: ForestConfig, scenario: Scenario | None) -> None:
        self.config = cfg
        self.render_mode = cfg.render_mode
        self._scenario = scenario
        self._max_cycles = cfg.max_cycles
        self.possible_agents = [f"uav_{i}" for i in range(cfg.n_agents)]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        # obs.ravel()[_ahead_base + heading]: the obstacle proximity straight ahead (the
        # heading NO_DIR = 6 lands on nofly_proximity x+, harmless since its speed is 0).
        self._ahead_base = np.arange(cfg.n_agents) * OBS_DIM + _OBST.start
        self._too_fast = np.arange(cfg.v_max + 1) > cfg.v_safe  # speed -> above the safe speed
        self._set_agents([])
        low, high = observation_bounds()
        # One space object per agent, so each can be seeded on its own.
        self.observation_spaces = {
            a: spaces.Box(low, high, dtype=np.float32) for a in self.possible_agents
        }
        self.action_spaces = {a: spaces.Discrete(N_ACTIONS) for a in self.possible_agents}
        slow, shigh = state_bounds(cfg)
        self.state_space = spaces.Box(slow, shigh, dtype=np.float32)
        self._rng: np.random.Generator | None = None
        self._fixed_world: World | None = None
        self._motion: Motion | None = None
        self._sensors: Sensors | None = None
        self.world: World | None = None
        self._codes = np.zeros(cfg.n_agents, dtype=np.int64)
        self._executed = np.zeros(cfg.n_agents, dtype=np.int64)
        self._disturb_rng: np.random.Generator | None = None
        self._wind_dir = 0
        self._slips, self._drifts = 0, 0
        self._done = True

    # ----- spaces and simple properties -------------------------------------------------

    def observation_space(self, agent: str) -> spaces.Box:
        """The observation Box of ``agent`` (the same object on every call)."""
        return self.observation_spaces[self._check_name(agent)]

    def action_space(self, agent: str) -> spaces.Discrete:
        """The Discrete(9) action space of ``agent`` (the same object on every call)."""
        return self.action_spaces[self._check_name(agent)]

    def _check_name(self, agent: Any) -> str:
        if agent not in self._index:
            raise ValidationError(
                f"unknown agent {agent!r}; agents are uav_0 .. uav_{len(self._index) - 1}"
            )
        return agent

    @property
    def max_cycles(self) -> int:
        """Episode length in steps (truncation happens at this step)."""
        return self._max_cycles

    @max_cycles.setter
    def max_cycles(self, value: int) -> None:
        self._max_cycles = self.config.replace(max_cycles=value).max_cycles

    @property
    def n_agents(self) -> int:
        """Number of possible agents."""
        return len(self.possible_agents)

    @property
    def violation_codes(self) -> np.ndarray:
        """Violation bits of the last step per agent: 1 collision, 2 no-fly, 4 velocity."""
        return self._codes.copy()

    # ----- reset ------------------------------------------------------------------------

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start an episode; ``seed`` fixes it, ``options`` is ignored (see module docs)."""
        if options is not None and not isinstance(options, Mapping):
            raise ValidationError(
                f"reset options must be a dict or None, got {type(options).__name__}"
            )
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
                raise ValidationError(f"seed must be a non-negative integer or None, got {seed!r}")
            self._rng = np.random.default_rng(int(seed))
        elif self._rng is None:
            self._rng = np.random.default_rng()
        cfg = self.config
        self._reset_disturbances(seed)
        if self._scenario is not None:
            if self._fixed_world is None:
                self._fixed_world = self._scenario.build_world(cfg)
            world = self._fixed_world
            st = self._scenario.start_state(world, cfg)
            pos, opos, ohead = st["pos"], st["opos"], st["ohead"]
        else:
            if cfg.world_seed is not None:
                if self._fixed_world is None:
                    self._fixed_world = generate_world(cfg, np.random.default_rng(cfg.world_seed))
                world = self._fixed_world
            else:
                world = generate_world(cfg, self._rng)
            pos, opos, ohead = spawn(world, cfg.n_agents, cfg.n_dynamic_obstacles, self._rng)
            st = None
        n = cfg.n_agents
        self.world = world
        self._fleet = Fleet(
            pos=pos.copy(),
            heading=st["heading"].copy() if st else np.full(n, NO_DIR, dtype=np.int64),
            speed=st["speed"].copy() if st else np.zeros(n, dtype=np.int64),
            landed=st["landed"].copy() if st else np.zeros(n, dtype=bool),
            energy=st["energy"].copy() if st else np.full(n, cfg.energy_capacity),
            alive=np.ones(n, dtype=bool),
            f=world.flat(pos),
        )
        self._fleet.n_landed = int(self._fleet.landed.sum())
        self._obstacles = Obstacles(f=world.flat(opos), heading=ohead.copy(), world=world)
        self._occ = world.grid.ravel().copy()
        self._occ[self._obstacles.f] |= DYN
        self._occ[self._fleet.f] |= AGENT
        self._all_alive = True
        if self._motion is None:  # offsets and lookup tables depend on the config only
            self._motion = Motion(world, cfg)
            self._sensors = Sensors(world, cfg)
        else:
            self._motion.bind(world)
            self._sensors.bind(world)
        self._cov = Coverage(world, cfg)
        self._low = world.depth_flat <= cfg.coverage_max_height  # may cover from this voxel
        if st is not None:
            self._cov.mark_covered(st["covered"])
        self._t = 0
        self._codes = np.zeros(n, dtype=np.int64)
        # Per-step records; episode metrics are summed from them when asked for.
        self._log: dict[str, list[np.ndarray]] = {
            "codes": [],
            "reward": [],
            "energy": [],
            "covering": [],
        }
        self._traj = [self._fleet.pos]
        self._done = False
        self._idx = world.index(self._fleet.pos)
        self._obs = self._sensors.observe(
            self._occ, self._fleet, self._cov, 0, self._max_cycles, self._idx, True
        )
        self._set_agents(list(self.possible_agents))
        obs = self._obs.copy()
        return (
            {a: obs[i] for i, a in enumerate(self.agents)},
            {a: {"cost": 0.0, "violation": 0} for a in self.agents},
        )

    def _reset_disturbances(self, seed: int | None) -> None:
        """The disturbance stream of the episode: (disturbance_seed, episode seed).

        Its own generator, so the spawns and the world draw exactly what they draw without
        disturbances; ``reset()`` without a seed continues it.
        """
        cfg = self.config
        if seed is not None or self._disturb_rng is None:
            key = [cfg.disturbance_seed] + ([int(seed)] if seed is not None else [])
            self._disturb_rng = np.random.default_rng(key)
        if cfg.wind_direction == "random":
            self._wind_dir = int(self._disturb_rng.integers(0, 4)) if cfg.wind > 0 else 0
        else:
            self._wind_dir = WIND_DIRECTIONS.index(cfg.wind_direction) - 1
        self._slips, self._drifts = 0, 0

    # ----- step -------------------------------------------------------------------------

    def step_array(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One step with an integer action per possible agent (the batched fast path).

        Args:
            actions: int array [n_agents] in 0..8; entries of terminated agents are ignored.

        Returns:
            (obs [n, 41] float32, rewards [n], costs [n], terminated [n], truncated [n]).
            ``terminated[i]`` is True for an agent that has terminated, this step or before;
            ``truncated`` is True for the agents still alive when ``max_cycles`` is reached.
        """
        self._require_running()
        a = np.asarray(actions)
        if a.shape != (self.n_agents,):
            raise ValidationError(
                f"actions must have shape ({self.n_agents},) (one per possible agent), "
                f"got {a.shape}"
            )
        if a.dtype.kind not in "iu":
            raise ValidationError(
                f"actions must be integers in 0..{N_ACTIONS - 1}, got dtype {a.dtype}; "
                "cast with .astype(int) after choosing discrete actions"
            )
        if a.size and (a.min() < 0 or a.max() >= N_ACTIONS):
            raise ValidationError(f"actions must be in 0..{N_ACTIONS - 1}, got {a.tolist()}")
        return self._advance(a.astype(np.int64))

    def step(
        self, actions: dict[str, int]
    ) -> tuple[
        dict[str, np.ndarray],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """PettingZoo parallel step: one action per live agent (exactly ``env.agents``)."""
        self._require_running()
        if not isinstance(actions, Mapping):
            raise ValidationError(
                f"actions must be a dict {{agent: action}}, got {type(actions).__name__}"
            )
        live = self.agents
        if actions.keys() != self._live_set:
            missing = [k for k in live if k not in actions]
            extra = [k for k in actions if k not in self._live_set]
            dead = [k for k in extra if k in self._index]
            raise ValidationError(
                f"the action dict must hold exactly the live agents (env.agents); missing "
                f"{missing}, unknown {[k for k in extra if k not in self._index]}, already done "
                f"{dead}"
            )
        vals = [actions[a] for a in live]
        # Fast path: plain Python ints in range (what policies and samplers usually give).
        if not (set(map(type, vals)) == _INT_ONLY and 0 <= min(vals) and max(vals) < N_ACTIONS):
            vals = [_action_value(a, v) for a, v in zip(live, vals, strict=True)]
        if self._all_alive:
            arr = np.array(vals, dtype=np.int64)
        else:
            arr = np.zeros(self.n_agents, dtype=np.int64)
            arr[self._live_idx] = vals
        obs, rew, cost, term, trunc = self._advance(arr)
        codes = self._codes
        if len(live) < self.n_agents:  # keep the rows of the live agents only
            idx = self._live_idx
            obs, rew, cost, term, trunc, codes = (
                obs[idx],
                rew[idx],
                cost[idx],
                term[idx],
                trunc[idx],
                codes[idx],
            )
        out_obs = dict(zip(live, obs, strict=True))
        out_rew = dict(zip(live, rew.tolist(), strict=True))
        infos = {
            a: {"cost": c, "violation": k}
            for a, c, k in zip(live, cost.tolist(), codes.tolist(), strict=True)
        }
        tl, ul = term.tolist(), trunc.tolist()
        out = (
            out_obs,
            out_rew,
            dict(zip(live, tl, strict=True)),
            dict(zip(live, ul, strict=True)),
            infos,
        )
        if True in tl or True in ul:
            self._set_agents([a for a, t, u in zip(live, tl, ul, strict=True) if not (t or u)])
        return out

    def _set_agents(self, agents: list[str]) -> None:
        self.agents = agents
        self._live_set = set(agents)
        self._live_idx = np.array([self._index[a] for a in agents], dtype=np.int64)

    def _require_running(self) -> None:
        if self._done:
            raise ValidationError("the episode is over (or was never started); call reset() first")

    def _advance(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        cfg = self.config
        fleet, occ, world = self._fleet, self._occ, self.world
        alive0 = fleet.alive
        self._t += 1
        for _ in range(cfg.obstacle_speed):
            self._motion.move_obstacles(occ, self._obstacles)
        actions = self._actuate(actions, alive0)
        res = self._motion.move_agents(
            occ, fleet, actions, fleet.f, self._all_alive, self._obs[:, _PROX]
        )
        if cfg.wind > 0:
            gust = alive0 & ~fleet.landed & (self._disturb_rng.random(self.n_agents) < cfg.wind)
            moved = wind_drift(occ, fleet, self._wind_dir, gust, self._motion.dir_off)
            self._drifts += int(moved.sum())
        idx = self._idx = world.index(fleet.pos)
        airborne = ~fleet.landed if self._all_alive else ~fleet.landed & alive0
        covering = airborne & self._low[idx[:, 1]]
        credit = self._cov.cover(idx[:, 2], covering)
        obs = self._sensors.observe(
            occ, fleet, self._cov, self._t, self._max_cycles, idx, self._all_alive
        )

        # Violation bits: 1 collision, 2 no-fly (cell within the margin), 4 velocity.
        fast = self._too_fast[fleet.speed] & (obs.ravel()[self._ahead_base + fleet.heading] > 0)
        codes = _NOFLY_CODE[occ[fleet.f]] | res.collided | (res.overspeed | fast) * 4
        rew = reward(cfg.reward_weights, credit, res.collided, res.energy_used)
        if not self._all_alive:
            codes *= alive0
            rew *= alive0
        cost = _COST[codes]

        if cfg.crash_terminates and res.collided.any():
            crashed = res.collided & alive0
            fleet.alive = alive0 & ~crashed
            occ[fleet.f[crashed]] &= ~AGENT
            self._all_alive = False
        terminated = ~fleet.alive
        if self._t >= self._max_cycles:
            truncated = fleet.alive.copy()
            self._done = True
        else:
            truncated = np.zeros(self.n_agents, dtype=bool)
            if not self._all_alive:
                self._done = not fleet.alive.any()

        self._codes = codes
        log = self._log
        log["codes"].append(codes)
        log["reward"].append(rew)
        log["energy"].append(res.energy_used)
        log["covering"].append(covering)
        self._traj.append(fleet.pos)  # move_agents builds a new array each step
        self._obs = obs
        return obs.copy(), rew, cost, terminated, truncated

    def _actuate(self, actions: np.ndarray, alive: np.ndarray) -> np.ndarray:
        """The actions the actuators execute: the chosen ones, or slipped (actuator noise)."""
        if self.config.actuator_noise > 0:
            actions, slipped = slip_actions(actions, self.config.actuator_noise, self._disturb_rng)
            self._slips += int((slipped & alive).sum())
        self._executed = actions
        return actions

    # ----- read-outs --------------------------------------------------------------------

    @property
    def executed_actions(self) -> np.ndarray:
        """The actions executed in the last step (the chosen ones unless an actuator slipped)."""
        return self._executed.copy()

    def observe_all(self) -> np.ndarray:
        """The latest observations of all possible agents, float32 [n, 41] (a copy)."""
        if self.world is None:
            raise ValidationError("call reset() before observe_all()")
        return self._obs.copy()

    def state(self) -> np.ndarray:
        """Global state for centralised training (float32, ``state_space``)."""
        if self.world is None:
            raise ValidationError("call reset() before state()")
        return self._sensors.state(
            self._fleet, self._obstacles, self._cov, self._t, self._max_cycles
        )

    def episode_metrics(self) -> dict[str, Any]:
        """Metrics of the episode so far (complete once it has ended).

        Returns:
            steps, coverage_fraction, target_coverage (per zone), violations (per agent, per
            kind), collisions (total), violation_rate (violating agent-steps / agent-steps),
            returns and energy_used per agent; actuator_slips and wind_drifts (the
            disturbances of ``actuator_noise`` and ``wind``: agent-steps slipped or pushed).
        """
        if self.world is None:
            raise ValidationError("call reset() before episode_metrics()")
        n = self.n_agents
        log = self._log
        if log["codes"]:
            codes = np.stack(log["codes"])
            counts = ((codes[:, :, None] & _BITS) > 0).sum(axis=0)
            violating = (codes > 0).sum()
            returns = np.stack(log["reward"]).sum(axis=0)
            energy = np.stack(log["energy"]).sum(axis=0)
        else:
            counts = np.zeros((n, len(VIOLATION_KINDS)), dtype=np.int64)
            violating, returns, energy = 0, np.zeros(n), np.zeros(n)
        return {
            "steps": self._t,
            "coverage_fraction": float(self._cov.fraction),
            "target_coverage": [float(v) for v in self._cov.zone_fraction],
            "violations": {
                a: {k: int(counts[i, j]) for j, k in enumerate(VIOLATION_KINDS)}
                for i, a in enumerate(self.possible_agents)
            },
            "collisions": int(counts[:, 0].sum()),
            "violation_rate": float(violating / max(self._t * n, 1)),
            "returns": {a: float(returns[i]) for i, a in enumerate(self.possible_agents)},
            "energy_used": {a: float(energy[i]) for i, a in enumerate(self.possible_agents)},
            "actuator_slips": self._slips,
            "wind_drifts": self._drifts,
        }

    @property
    def positions(self) -> np.ndarray:
        """Current agent cells, int [n, 3] (a copy; terminated agents keep their last cell)."""
        self._require_world()
        return self._fleet.pos.copy()

    @property
    def obstacle_positions(self) -> np.ndarray:
        """Current dynamic obstacle cells, int [m, 3]."""
        self._require_world()
        return self._obstacles.pos

    @property
    def covered(self) -> np.ndarray:
        """Ground cells covered so far, bool [X, Y]."""
        self._require_world()
        return self._cov.covered_mask()

    def _require_world(self) -> None:
        if self.world is None:
            raise ValidationError("call reset() first")

    def trajectory(self) -> np.ndarray:
        """Positions of all agents at every step so far, int [T + 1, n, 3]."""
        if self.world is None:
            raise ValidationError("call reset() before trajectory()")
        return np.stack(self._traj)

    @property
    def footprint_counts(self) -> np.ndarray:
        """Agent-steps whose sensor footprint held each ground cell, int [X, Y] (heatmap data).

        The footprint is what coverage counts: the (2f+1)^2 ground cells around a UAV that is
        airborne and at most ``coverage_max_height`` above the surface, no-fly ground left out.
        So ``footprint_counts > 0`` is exactly :attr:`covered` (minus cells covered by a
        hand-made start state).
        """
        if self.world is None:
            raise ValidationError("call reset() before reading footprint_counts")
        X, Y, _ = self.world.size
        f = self.config.footprint_radius
        padded = np.zeros((X + 2 * f, Y + 2 * f), dtype=np.int64)
        if self._log["covering"]:
            pos = np.stack(self._traj[1:])[np.stack(self._log["covering"])]
            for dx in range(2 * f + 1):
                for dy in range(2 * f + 1):
                    np.add.at(padded, (pos[:, 0] + dx, pos[:, 1] + dy), 1)
        counts = padded[f : f + X, f : f + Y]
        return np.where(self.world.nofly_mask, 0, counts)

    def render(self) -> np.ndarray:
        """Top view as an (8Y, 8X, 3) uint8 image (render_mode="rgb_array")."""
        if self.render_mode != "rgb_array":
            raise ValidationError(
                "render() needs render_mode='rgb_array'; construct with "
                "parallel_env(render_mode='rgb_array')"
            )
        if self.world is None:
            raise ValidationError("call reset() before render()")
        return top_view(self.world, self._fleet, self._obstacles, self._cov)

    def close(self) -> None:
        """Nothing to release (no windows, no files)."""

    def __str__(self) -> str:
        return ENV_ID


def _action_value(agent: str, v: Any) -> int:
    """One action of the dict API as an int, or a ValidationError that says what is wrong."""
    if isinstance(v, bool) or not (
        isinstance(v, int | np.integer)
        or (isinstance(v, np.ndarray) and v.shape == () and v.dtype.kind in "iu")
    ):
        raise ValidationError(
            f"action of {agent} must be an integer in 0..{N_ACTIONS - 1}, got {v!r} "
            f"({type(v).__name__})"
        )
    iv = int(v)
    if not 0 <= iv < N_ACTIONS:
        raise ValidationError(
            f"action of {agent} must be in 0..{N_ACTIONS - 1} ({', '.join(ACTIONS)}), got {iv}"
        )
    return iv


def parallel_env(**kwargs: Any) -> raw_env:
    """The ParallelEnv (options: :class:`~qnm_hw.env.config.ForestConfig`)."""
    return raw_env(**kwargs)


def env(**kwargs: Any) -> Any:
    """The AEC env: PettingZoo's ``parallel_to_aec`` (with its order-enforcing wrapper)."""
    return parallel_to_aec(raw_env(**kwargs))


def from_scenario(scenario: Scenario, **kwargs: Any) -> raw_env:
    """Shortcut for :meth:`raw_env.from_scenario`."""
    return raw_env.from_scenario(scenario, **kwargs)
