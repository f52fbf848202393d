"""The hybrid's policy object: it exists without its learner, binds to backends, acts the same.

Issue 35: ``export`` reads a checkpoint into a :class:`~qnm_hw.hybrid.HybridPolicy` without an
environment, a learner or a training backend; a bound policy decides exactly as the learner
that trained it; ``create_backend`` takes a :class:`~qnm_hw.core.registry.Profile`, so a port's
reference twin is never written to disk.
"""

from __future__ import annotations

import numpy as np
import pytest

from qnm_hw.core import registry
from qnm_hw.core.errors import BackendUnavailable, UserError
from qnm_hw.env import forest_uav_v0
from qnm_hw.evaluation.bundle import export_bundle, load_bundle
from qnm_hw.hybrid import HybridPolicy
from qnm_hw.runs import driver
from qnm_hw.spiking import learner


def test_export_builds_no_env_learner_or_backend(trained_run, exported, tmp_path, monkeypatch):
    def unavailable(*_args, **_kwargs):
        raise BackendUnavailable("no backend, environment or learner may be built by export")

    monkeypatch.setattr(registry, "check_backend", unavailable)  # every backend refuses
    monkeypatch.setattr(forest_uav_v0, "parallel_env", unavailable)
    monkeypatch.setattr(learner.SpikingDQN, "__init__", unavailable)
    out = export_bundle(trained_run, tmp_path / "offline")
    offline, normal = load_bundle(out), load_bundle(exported)
    assert offline.planner_state["params"] == normal.planner_state["params"]
    for field in ("w_hidden", "w_out", "b_hidden", "b_out"):
        assert np.array_equal(getattr(offline.spec, field), getattr(normal.spec, field))
    assert offline.spec.dynamics == normal.spec.dynamics
    assert (out / "network.nir").read_bytes() == (exported / "network.nir").read_bytes()


def test_a_bound_policy_acts_as_the_learner_that_trained_it(exported):
    bundle = load_bundle(exported)
    cfg = bundle.config
    env = driver.make_env(cfg)
    algo = driver.make_algorithm(cfg, driver.env_spec(env))
    policy = HybridPolicy.from_bundle(bundle).on(cfg.quantum.backend, cfg.neuro.backend)
    try:
        algo.load_policy(bundle.spec, bundle.planner_state)
        for k in range(2):
            seed = driver.episode_seed(cfg.seed, k, evaluation=True)
            via_learner = driver.run_episode(
                env, algo, seed=seed, episode=0, explore=False, learn=False, record=True
            )
            via_policy = driver.run_policy_episode(env, policy, seed=seed, record=True)
            for key in ("return", "coverage", "violation_rate"):
                assert via_policy.metrics[key] == via_learner.metrics[key]
            assert np.array_equal(via_policy.trace["actions"], via_learner.trace["actions"])
            assert np.array_equal(via_policy.trace["z"], via_learner.trace["z"])
    finally:
        algo.close()
        policy.close()
        env.close()


def test_an_unbound_policy_says_how_to_bind_it(exported):
    policy = HybridPolicy.from_bundle(load_bundle(exported))
    obs = np.zeros((policy.n, 41), dtype=np.float32)
    with pytest.raises(UserError, match=r"policy\.on\(quantum, neuro\)"):
        policy.act(obs)


def test_create_backend_takes_a_profile_object_and_checks_its_kind():
    twin = registry.Profile(
        name="twin-of-torch-lif",
        kind="neuromorphic",
        implementation="twin",
        options={"of": "torch-lif"},
    )
    assert registry.create_backend(twin, "neuromorphic").name == "twin-of-torch-lif"
    with pytest.raises(UserError, match="is a neuromorphic backend; a quantum backend"):
        registry.create_backend(twin, "quantum")
