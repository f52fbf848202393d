"""The hybrid's modelled energy gauge: the SNN at 45 nm plus the planner's classical cost."""

from __future__ import annotations

import numpy as np
import pytest

from qnm_hw.hardware.neuromorphic.energy import energy_per_decision, planner_energy_j, planner_ops
from qnm_hw.hybrid.plans import plan_features
from qnm_hw.runs.driver import env_spec, make_algorithm, make_env


def test_hybrid_gauge_is_snn_45nm_plus_the_planners_counted_cost(tiny_config):
    cfg = tiny_config("hybrid", 1)
    env = make_env(cfg)
    algo = make_algorithm(cfg, env_spec(env))
    try:
        q = cfg.quantum
        # The paper's QAOA shape: 64 plans, 11 Z/ZZ terms, 34 angles, 24 parameters.
        planner = planner_energy_j(planner_ops(64, 11, 34, 24, q.shots, q.replan_every))
        assert algo.policy.planner_energy_j == pytest.approx(planner)
        env.reset(seed=0)
        obs = env.observe_all()
        algo.begin_episode(obs, explore=False, episode=0, record=False)
        res = algo.act(obs, explore=False)
        inputs = np.concatenate([obs, plan_features(res.trace["z"])], axis=1)
        dec = algo.runner.decide(inputs.astype(np.float32))
        snn = float(energy_per_decision(dec, algo.runner.spec, "snn-45nm").mean())
        assert res.gauges["energy_per_decision_j"] == pytest.approx(planner + snn)
    finally:
        algo.close()
        env.close()
