"""The causal decision graph: counterfactual interventions on a trained hybrid policy.

For recorded observations, each observation field (a group of the layout, e.g. the no-fly
proximities) is intervened on — set to its "absent" value 0 and to its "extreme" value 1 —
and so is the latent plan (replaced by every other plan's features). The edge weight from a
cause to an effect is the mean total-variation distance between the effect's distribution
before and after the intervention:

* field -> z: the exact plan distribution pi_quantum(z | o);
* field -> a and z -> a: the greedy action of the spiking network (as a one-hot distribution
  averaged over the recorded steps), so an edge of weight 0.3 means the intervention changes
  30% of the decisions.

The graph is JSON (nodes, weighted edges, method); the report draws it
(:func:`qnm_hw.evaluation.plots.plot_causal_graph`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from qnm_hw.env.layout import N_ACTIONS, OBS_LAYOUT

#: Observation fields that are intervened on (the agent's own state is left alone).
CAUSE_FIELDS = (
    "obstacle_proximity",
    "nofly_proximity",
    "agent_proximity",
    "target_direction",
    "coverage_local",
    "temperature_gradient",
    "depth",
)


def _tv(p: np.ndarray, q: np.ndarray) -> float:
    return float(0.5 * np.abs(p - q).sum(axis=-1).mean())


def _onehot(actions: np.ndarray) -> np.ndarray:
    return np.eye(N_ACTIONS)[actions].mean(axis=0)


def causal_graph(
    obs: np.ndarray, plan_dist: Any, greedy_action: Any, z: np.ndarray
) -> dict[str, Any]:
    """Build the graph from recorded observations ``obs [m, OBS_DIM]`` and plans ``z [m]``.

    Args:
        obs: Recorded observations.
        plan_dist: ``obs -> [m, 64]`` exact plan distributions.
        greedy_action: ``(obs, z) -> [m]`` greedy actions of the motor layer.
        z: The plans chosen at those steps.
    """
    base_p = plan_dist(obs)
    base_a = _onehot(greedy_action(obs, z))
    edges = []
    for name in CAUSE_FIELDS:
        sl = OBS_LAYOUT[name]
        dz, da = 0.0, 0.0
        for value in (0.0, 1.0):
            o = obs.copy()
            o[:, sl] = value
            dz += 0.5 * _tv(plan_dist(o), base_p)
            da += 0.5 * float(0.5 * np.abs(_onehot(greedy_action(o, z)) - base_a).sum())
        edges.append({"source": name, "target": "z", "weight": dz})
        edges.append({"source": name, "target": "a", "weight": da})
    # z -> a: replace every agent's plan by each other plan in turn.
    rng = np.random.default_rng(0)
    alt = [(z + k) % 64 for k in rng.choice(np.arange(1, 64), size=8, replace=False)]
    za = float(
        np.mean([0.5 * np.abs(_onehot(greedy_action(obs, zz)) - base_a).sum() for zz in alt])
    )
    edges.append({"source": "z", "target": "a", "weight": za})
    return {
        "nodes": [*CAUSE_FIELDS, "z", "a"],
        "edges": edges,
        "samples": int(len(obs)),
        "method": "counterfactual interventions (field set to 0 and to 1; plan replaced); edge "
        "weight = mean total-variation distance of the effect's distribution",
    }
