"""What a port builds: each backend once, one runner per side, no learner (issue 35).

The constructions are counted where every backend and runner is made (``Backend.__init__`` and
``Runner.__init__``, the real ones called through), on a real port onto the Loihi emulator,
which takes the fit path (the bundle was trained on torch-lif); the fit is shortened (fewer
calibration episodes and steps), which changes no construction.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from qnm_hw.core import registry
from qnm_hw.evaluation import port
from qnm_hw.evaluation.bundle import load_bundle
from qnm_hw.hardware.neuromorphic.backend import Runner
from qnm_hw.hybrid.algorithm import HybridCTDE
from qnm_hw.runs import driver
from qnm_hw.spiking.learner import SpikingDQN


@pytest.fixture
def built(monkeypatch):
    """Counters of the backends (by profile name), runners and learners constructed."""
    seen: dict[str, Counter] = {"backends": Counter(), "runners": Counter(), "learners": Counter()}

    def counting(cls, counter, key):
        init = cls.__init__

        def wrapped(self, *args, **kwargs):
            init(self, *args, **kwargs)
            seen[counter][key(self)] += 1

        monkeypatch.setattr(cls, "__init__", wrapped)

    counting(registry.Backend, "backends", lambda b: b.name)
    counting(Runner, "runners", lambda r: r.backend)
    for learner in (HybridCTDE, SpikingDQN):
        counting(learner, "learners", lambda obj: type(obj).__name__)
    return seen


def test_a_port_builds_each_backend_once_and_no_learner(bundle_copy, tmp_path, monkeypatch, built):
    monkeypatch.setattr(port, "CALIBRATION_EPISODES", 3)
    monkeypatch.setattr(port, "VALIDATION_EPISODES", 1)
    r = port.port_check(
        bundle_copy,
        "aer-statevector",
        "loihi-emu",
        episodes=1,
        out=tmp_path / "p",
        finetune_steps=2,
    )
    assert r.report["margin_finetuned"]  # the fit path ran (torch-lif -> loihi dynamics)
    assert r.report["calibration_episodes"] == 3
    # Reference: aer-statevector + the twin of torch-lif (which builds torch-lif inside it);
    # target: aer-statevector + loihi-emu. Before, the calibration rollouts bound a second
    # reference and the fit built loihi-emu twice more for its dynamics.
    assert built["backends"] == Counter(
        {"aer-statevector": 2, "twin-of-torch-lif": 1, "torch-lif": 1, "loihi-emu": 1}
    )
    assert built["runners"] == Counter({"twin-of-torch-lif": 1, "loihi-emu": 1})
    assert not built["learners"]


def test_the_counters_see_a_learner_and_a_second_build(bundle_copy, built):
    # The counters are live: what the port must not do is counted when it happens.
    cfg = load_bundle(bundle_copy).config
    env = driver.make_env(cfg)
    algo = driver.make_algorithm(cfg, driver.env_spec(env))
    try:
        assert built["learners"]["HybridCTDE"] == 1 and built["learners"]["SpikingDQN"] >= 1
        assert sum(built["backends"].values()) >= 2 and built["runners"]
    finally:
        algo.close()
        env.close()


def test_a_rewound_reference_rolls_out_as_a_freshly_bound_one(exported):
    bundle = load_bundle(exported)
    env = driver.make_env(bundle.config)
    ref, _ = port._bind(bundle, port.REFERENCE[0], port._reference_profile(bundle), [])
    fresh, _ = port._bind(bundle, port.REFERENCE[0], port._reference_profile(bundle), [])
    try:
        rewind = port._rewind(ref)
        port._evaluate(ref, env, 1, 2)  # the reference episodes move both random streams
        rewind()
        _, again = port._evaluate(ref, env, 7, 2)
        _, first = port._evaluate(fresh, env, 7, 2)
        for a, b in zip(again, first, strict=True):
            for key in ("actions", "z", "network_actions", "obs"):
                np.testing.assert_array_equal(a[key], b[key])
        # ...and without the rewind the same seeds give other plans (the streams moved).
        _, moved = port._evaluate(ref, env, 7, 2)
        assert any(not np.array_equal(m["z"], f["z"]) for m, f in zip(moved, first, strict=True))
    finally:
        for policy in (ref, fresh):
            policy.close()
        env.close()


def test_the_recorded_network_actions_are_the_greedy_actions(exported):
    bundle = load_bundle(exported)
    env = driver.make_env(bundle.config)
    ref, _ = port._bind(bundle, port.REFERENCE[0], port._reference_profile(bundle), [])
    try:
        _, traces = port._evaluate(ref, env, 3, 2)
        obs, z = port._rows(traces)
        recorded = port._recorded_actions(ref, traces)
        np.testing.assert_array_equal(recorded, ref.greedy_actions(obs, z))
        traces[0]["network_actions"][0, :] = -1  # a step the network did not decide
        np.testing.assert_array_equal(port._recorded_actions(ref, traces), recorded)
    finally:
        ref.close()
        env.close()
