"""The agent's decision workload, for the neuromorphic calibration jobs.

A calibration job runs a network on recorded inputs. The default inputs are what the hybrid
policy feeds its spiking network in the forest: rows ``[observation, plan features]`` from
rollouts of the rule-based prior, with the prior's plan; the default network is a demo-sized,
seeded stand-in with the forest guard. Both are the agent's knowledge, so they live here and
the command line hands them to :func:`qnm_hw.calibration.run_calibration` as a
:class:`~qnm_hw.calibration.jobs.Workload`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from qnm_hw.agent.guard import default_guard
from qnm_hw.agent.plans import PLAN_FEATURE_DIM, plan_costs, plan_features, plan_prior
from qnm_hw.agent.prior import prior_actions
from qnm_hw.env import forest_uav_v0
from qnm_hw.env.layout import OBS_DIM
from qnm_hw.hardware.neuromorphic.spec import NetworkSpec


class PriorRollouts:
    """The default calibration workload: prior-policy rollouts and a stand-in network."""

    @staticmethod
    def network(settings: dict[str, Any]) -> NetworkSpec:
        """The job's stand-in network (see :func:`settings_network`)."""
        return settings_network(settings)

    @staticmethod
    def inputs(settings: dict[str, Any]) -> np.ndarray:
        """Recorded network inputs (see :func:`recorded_inputs`)."""
        return recorded_inputs(settings)


def recorded_inputs(settings: dict[str, Any]) -> np.ndarray:
    """Network inputs ``[rows, OBS_DIM + PLAN_FEATURE_DIM]`` from prior-policy rollouts."""
    env = forest_uav_v0.parallel_env(
        size=tuple(settings.get("size", (20, 20, 6))),
        n_agents=int(settings.get("n_agents", 4)),
        max_cycles=int(settings.get("max_cycles", 50)),
    )
    rows = []
    for ep in range(int(settings.get("episodes", 1))):
        env.reset(seed=int(settings.get("seed", 0)) + ep)
        obs = env.observe_all()
        alive = np.ones(obs.shape[0], dtype=bool)
        while alive.any():
            z = plan_prior(*plan_costs(obs)).argmax(axis=1)
            rows.append(np.concatenate([obs, plan_features(z)], axis=1)[alive])
            obs, _, _, term, trunc = env.step_array(prior_actions(obs))
            alive = ~(term | trunc)
    env.close()
    x = np.concatenate(rows).astype(np.float32)
    limit = int(settings.get("max_rows", 400))
    if len(x) > limit:  # an even spread over the episodes, not just the first steps
        x = x[np.linspace(0, len(x) - 1, limit).astype(int)]
    return x


def settings_network(settings: dict[str, Any]) -> NetworkSpec:
    """The job's stand-in network (when no policy is given): demo-sized, seeded, with guard."""
    n_in = OBS_DIM + PLAN_FEATURE_DIM
    return NetworkSpec.random(
        n_in,
        int(settings.get("n_hidden", 128)),
        seed=int(settings.get("seed", 0)),
        steps=int(settings.get("steps", 20)),
        guard=default_guard(n_in),
    )
