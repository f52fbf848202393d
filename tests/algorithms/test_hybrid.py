"""The hybrid learner: who decided, demonstrations then RL, the planner's returns, ablations."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from qnm_hw.core.config import load_config
from qnm_hw.core.errors import ConfigError
from qnm_hw.hybrid.algorithm import HybridCTDE
from qnm_hw.hybrid.config import ablation_overrides
from qnm_hw.hybrid.fusion import fuse, who_decided
from qnm_hw.runs import driver as runs
from qnm_hw.runs.driver import make_env
from qnm_hw.safety.shield import unsafe_actions

FAST = {
    "quantum": {"backend": "aer-statevector", "shots": 100},
    "neuro": {"backend": "torch-lif", "n_hidden": 32, "steps_per_decision": 10, "demo_episodes": 0},
    "train": {"batch_size": 16, "eval_every": 2, "eval_episodes": 1},
}


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _config(tiny_config, tmp_path, episodes=3, **tables):
    merged = {k: dict(v) for k, v in FAST.items()}
    for key, value in tables.items():
        merged.setdefault(key, {}).update(value)
    return tiny_config("hybrid", episodes, out=tmp_path / "run", **merged)


def test_who_decided_follows_the_precedence_and_sums_to_one():
    final = np.array([1, 2, 3, 4, 5])
    neuro = np.array([1, 0, 0, 0, 0])
    plan = np.array([0, 2, 0, 0, 5])
    prior = np.array([0, 2, 3, 0, 0])
    explored = np.array([False, False, False, True, False])
    got = who_decided(final, neuro, plan, prior, explored)
    # Agent 1: plan and prior agree -> the plan (before the prior); agent 4: explored.
    assert got == {
        "decided_shield": 0.0,
        "decided_explore": 0.2,
        "decided_neuro": 0.2,
        "decided_plan": 0.4,
        "decided_prior": 0.2,
    }
    # The shield's replacement comes first, even of an explored or the network's action.
    shielded = np.array([True, False, False, True, False])
    got = who_decided(final, neuro, plan, prior, explored, shielded)
    assert got["decided_shield"] == 0.4 and got["decided_explore"] == 0.0
    assert got["decided_neuro"] == 0.0 and sum(got.values()) == pytest.approx(1.0)


def test_fusion_never_overrides_a_decided_network_and_settles_its_ties():
    """Known answers of layer 4: a decided network stands even where plan and prior agree;
    a tie goes to the plan if tied, else the prior's action if tied, else the prior's best
    tied action; a silent network fails over to the prior's action."""
    smoothed = np.array(
        [
            [0, 5, 1, 0, 0, 0, 0, 0, 0],  # decided: action 1
            [0, 4, 4, 0, 0, 0, 0, 0, 0],  # tie 1/2, plan suggests 2
            [0, 4, 4, 0, 0, 0, 0, 0, 0],  # tie 1/2, plan 5 (not tied), prior 2
            [0, 4, 4, 0, 0, 0, 0, 0, 0],  # tie 1/2, neither tied: the prior scores 1 over 2
            [0, 0, 0, 0, 0, 0, 0, 0, 0],  # silent
        ],
        dtype=float,
    )
    plan_a = np.array([3, 2, 5, 5, 5])
    prior_a = np.array([3, 1, 2, 6, 6])
    scores = np.zeros((5, 9))
    scores[3, [1, 2]] = [2.0, 1.0]
    got = fuse(smoothed, (plan_a, prior_a, scores), margin=0.0)
    assert got.tolist() == [1, 2, 2, 1, 6]


def test_demonstrations_then_rl(tiny_config, tmp_path):
    cfg = _config(tiny_config, tmp_path, neuro={"demo_episodes": 1, "pretrain_updates": 20})
    rows = _rows(runs.train(cfg) / "metrics.csv")
    first, later = rows[0], rows[1:]
    # The prior acts (through the shield, which vetoes its speeding past v_safe).
    demo_shares = float(first["decided_prior"]) + float(first["decided_shield"])
    assert demo_shares == 1.0 and float(first["decided_prior"]) > 0.5
    assert float(first["decided_neuro"]) == 0.0
    assert float(first["pretrain_margin_loss"]) >= 0.0  # the warm start ran
    for row in later:  # RL: the network decides, batches carry demonstrations (margin loss)
        assert float(row["decided_neuro"]) > 0.0
        assert float(row["loss_margin_loss"]) > 0.0
        fo, nf, qf = (float(row[k]) for k in ("failovers", "neuro_failovers", "quantum_failovers"))
        assert max(nf, qf) <= fo <= nf + qf  # an agent fails over for one reason or both
        sources = ("neuro", "plan", "prior", "explore", "shield")
        shares = sum(float(row[f"decided_{k}"]) for k in sources)
        assert shares == pytest.approx(1.0)


def test_count_margin_reaches_the_learner_and_trains(tiny_config, tmp_path):
    cfg = _config(tiny_config, tmp_path, neuro={"count_margin": 4.0, "count_margin_weight": 0.3})
    rows = _rows(runs.train(cfg) / "metrics.csv")
    hinge = [float(r["loss_count_margin_loss"]) for r in rows if r["loss_count_margin_loss"]]
    assert hinge and max(hinge) > 0.0  # thin decisions met the hinge in training
    with pytest.raises(ConfigError, match="count_margin"):
        load_config("demo", overrides={"neuro": {"count_margin": -1.0}})


def test_planner_raises_the_probability_of_a_plan_with_a_positive_advantage(tiny_config, tmp_path):
    from qnm_hw.runs.driver import env_spec, make_env

    cfg = _config(tiny_config, tmp_path)
    env = make_env(cfg)
    env.reset(seed=1)
    obs = env.observe_all()
    algo = HybridCTDE(cfg, env_spec(env))
    try:
        pi = algo.planner.distribution(obs)
        z = pi.argsort(axis=1)[:, -3]  # a feasible plan that is not the favourite
        ret = np.array([5.0, -5.0])  # agent 0's segment went well, agent 1's badly
        algo._segments = [{"obs": obs, "z": z, "ret": ret}]
        info = algo._train_planner()
        after = algo.planner.distribution(obs)
    finally:
        algo.close()
        env.close()
    rows = np.arange(2)
    assert after[0, z[0]] > pi[rows, z][0]
    assert after[1, z[1]] < pi[rows, z][1]
    assert info["planner_abs_advantage"] > 0


@pytest.mark.parametrize("ablation", ["planner", "uniform-plans", "fusion"])
def test_ablations_run(tiny_config, tmp_path, ablation):
    from qnm_hw.hybrid.planner import make_planner
    from qnm_hw.runs.directory import RunDirectory

    cfg = _config(tiny_config, tmp_path, episodes=2, **ablation_overrides([ablation]))
    run_dir = runs.train(cfg)
    rows = _rows(run_dir / "metrics.csv")
    planner = RunDirectory(run_dir).load_latest()[1].state["planner"]
    moved = not np.allclose(planner["params"], make_planner("qaoa", n_agents=2).params)
    if ablation == "fusion":
        assert all(float(r["fusion_overrides"]) == 0 for r in rows)
        assert moved  # the circuit planner still learns
    else:  # no circuit: the planner is neither sampled nor trained
        assert all(float(r["circuit_executions"]) == 0 for r in rows)
        assert not moved


def test_unknown_ablation_is_a_config_error():
    with pytest.raises(ConfigError, match="choose from"):
        ablation_overrides(["quantum"])


@pytest.mark.parametrize("shield", [True, False])
def test_shield_vetoes_every_unsafe_action(tiny_config, tmp_path, shield):
    """With the shield no executed action is one the observation shows unsafe, though the
    policy proposed some (the vetoes); switched off, it never intervenes."""
    cfg = _config(tiny_config, tmp_path, episodes=2, safety={"shield": shield})
    run_dir = runs.train(cfg)
    rows = _rows(run_dir / "metrics.csv")
    trace = np.load(run_dir / "trace.npz")
    obs, acts = trace["obs"].reshape(-1, trace["obs"].shape[-1]), trace["actions"].reshape(-1)
    e = make_env(cfg).unwrapped.config
    unsafe = unsafe_actions(obs, sensor_radius=e.sensor_radius, v_max=e.v_max, v_safe=e.v_safe)
    executed_unsafe = unsafe[np.arange(len(acts)), acts]
    vetoes = sum(float(r["shield_interventions"]) for r in rows)
    if shield:
        assert not executed_unsafe.any() and vetoes > 0
        assert all(float(r["decided_shield"]) > 0 for r in rows)
    else:
        assert vetoes == 0 and all(float(r["decided_shield"]) == 0 for r in rows)


def test_planner_calls_wait_as_long_as_the_backends_measured_jobs_need(tiny_config, tmp_path):
    """The configured timeout is a floor; a backend measured to be slow gets ten times its
    expected job time (qnm_hw.hardware.quantum.timing), so a slow job is not taken for a hang."""
    from qnm_hw.runs.driver import env_spec, make_env

    cfg = _config(tiny_config, tmp_path, safety={"timeout_s": 30.0})
    env = make_env(cfg)
    env.reset(seed=1)
    obs = env.observe_all()
    algo = HybridCTDE(cfg, env_spec(env))
    timeouts = []
    real_call = algo.policy.qcall.call

    def spied(fn, **kwargs):
        timeouts.append(kwargs["timeout_s"])
        return real_call(fn, **kwargs)

    algo.policy.qcall.call = spied
    try:
        algo.begin_episode(obs, explore=False, episode=0)
        algo.act(obs, explore=False)  # a fresh backend: the configured timeout
        algo.qbackend.job_clock.record(2, 40.0)  # 20 s per experiment, as if measured
        algo.begin_episode(obs, explore=False, episode=1)
        algo.act(obs, explore=False)
    finally:
        algo.close()
        env.close()
    assert timeouts == [30.0, 400.0]  # 10 x 2 agents' circuits x 20 s
