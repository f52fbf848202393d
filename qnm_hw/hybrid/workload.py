"""The agent's decision workload, for the neuromorphic calibration jobs.

A calibration job runs a network on recorded inputs. The default inputs are what the hybrid
policy feeds its spiking network in the forest: rows ``[observation, plan features]`` from
rollouts of the rule-based prior, with the prior's plan (under ``[quantum] observation =
"split"``, the network's fields of the observation: :mod:`qnm_hw.hybrid.split`); the default
network is the one the
run being calibrated for would start training from (its sizes, readout, guard and seed).
Both are the agent's knowledge, so they live here and the command line hands them to
:func:`qnm_hw.calibration.run_calibration` as a :class:`~qnm_hw.calibration.jobs.Workload`.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from qnm_hw.core.errors import ValidationError
from qnm_hw.env import forest_uav_v0
from qnm_hw.hardware.neuromorphic.spec import NetworkSpec
from qnm_hw.hybrid.plans import plan_costs, plan_prior
from qnm_hw.hybrid.split import observation_split
from qnm_hw.safety.prior import prior_actions
from qnm_hw.spiking.learner import DQNConfig, initial_network


class PriorRollouts:
    """The default calibration workload: prior-policy rollouts and the run's untrained network.

    Args:
        learner: The spiking DQN's settings of the run being calibrated for (the hybrid's
            :func:`qnm_hw.hybrid.algorithm.learner_config`): the network is the one that run
            would start training from (:func:`~qnm_hw.spiking.learner.initial_network`), so the
            record fits its sizes, readout and guard.
        observation: The run's ``[quantum] observation`` (which fields the network reads).
    """

    def __init__(self, learner: DQNConfig, observation: str = "full") -> None:
        self.split = observation_split(observation)
        if learner.n_in != self.split.n_network_inputs:
            raise ValidationError(
                f"the calibration workload feeds {self.split.n_network_inputs} inputs "
                f"(the {observation} observation's network fields + plan features), but the "
                f"learner takes {learner.n_in}"
            )
        self.learner = learner

    def network(self, settings: dict[str, Any]) -> NetworkSpec:
        """The run's initial network; the job's non-null ``network`` settings override it."""
        chosen = {k: v for k, v in settings.items() if v is not None}
        return initial_network(replace(self.learner, **chosen))

    def inputs(self, settings: dict[str, Any]) -> np.ndarray:
        """Recorded network inputs (see :func:`recorded_inputs`)."""
        return recorded_inputs(settings, self.split.mode)


def recorded_inputs(settings: dict[str, Any], observation: str = "full") -> np.ndarray:
    """Network inputs ``[rows, n_in]`` from prior-policy rollouts.

    ``n_in`` is ``OBS_DIM + PLAN_FEATURE_DIM`` for the ``full`` observation, the network's
    fields + plan features for ``split`` (:mod:`qnm_hw.hybrid.split`).
    """
    split = observation_split(observation)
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
            rows.append(split.network_inputs(obs, z)[alive])
            obs, _, _, term, trunc = env.step_array(prior_actions(obs))
            alive = ~(term | trunc)
    env.close()
    x = np.concatenate(rows).astype(np.float32)
    limit = int(settings.get("max_rows", 400))
    if len(x) > limit:  # an even spread over the episodes, not just the first steps
        x = x[np.linspace(0, len(x) - 1, limit).astype(int)]
    return x
