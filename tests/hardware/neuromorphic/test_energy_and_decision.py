"""Energy model known answers; decision explainability fields; profiles and input checks."""

import numpy as np
import pytest

from qnm_hw.core.errors import ConfigError, ValidationError
from qnm_hw.hardware.neuromorphic import NetworkSpec, load_backend
from qnm_hw.hardware.neuromorphic.backend import make_decision
from qnm_hw.hardware.neuromorphic.energy import energy_per_decision, planner_energy_j, planner_ops
from qnm_hw.hybrid.planner import QuantumPlanner


def test_decision_fields_known_answer():
    spec = NetworkSpec.random(3, 4, 4, seed=0, decode_scale=2.0, decode_offset=1.0)
    counts = np.array([[4, 0, 0, 0], [2, 2, 0, 0], [0, 0, 0, 0], [1, 3, 0, 0]])
    d = make_decision(spec, counts, np.array([5, 5, 5, 5]), np.zeros(4), t0=0.0)
    np.testing.assert_array_equal(d.q_values[0], [9, 1, 1, 1])
    np.testing.assert_array_equal(d.actions, [0, 0, 0, 1])  # ties -> lowest index
    np.testing.assert_allclose(d.spike_entropy, [0.0, 1.0, 2.0, 0.8112781], rtol=1e-6)
    np.testing.assert_allclose(d.confidence, [1.0, 0.0, 0.0, 0.5])
    np.testing.assert_allclose(d.margin, [8.0, 0.0, 0.0, 4.0])
    np.testing.assert_allclose(d.rates_hz[0], [200, 0, 0, 0])  # 4 spikes / 20 ms


def test_energy_known_answer_per_node():
    # 3 inputs, 4 hidden, 2 outputs, no guard, 20 steps; 10 hidden spikes, 3 + 1 output spikes.
    spec = NetworkSpec.random(3, 4, 2, seed=0)
    assert spec.steps == 20 and np.count_nonzero(spec.w_hidden) == 12
    d = make_decision(spec, np.array([[3, 1]]), np.array([10]), np.array([0]), t0=0.0)
    pj = 1e-12
    # snn-45nm: 12 input MACs x 9.6 pJ + 20 synops x 5.9 pJ + 120 neuron updates x 15.5 pJ.
    assert energy_per_decision(d, spec)[0] == pytest.approx(2093.2 * pj)
    # dense-45nm, same shape: (3*4 + 4*2) MACs x (3.7 + 0.9 + 5.0) pJ.
    assert energy_per_decision(d, spec, "dense-45nm")[0] == pytest.approx(192.0 * pj)
    # loihi-14nm: (20 + 12*20) synops x 23.6 + 120 updates x 81 + 14 spikes x 1.7 pJ.
    assert energy_per_decision(d, spec, "loihi-14nm")[0] == pytest.approx(15879.8 * pj)
    with pytest.raises(ValidationError):
        energy_per_decision(d, spec, "loihi")  # a node must be named
    # A population-coded readout (2 neurons per action): the dense network still has 2 outputs.
    pop = NetworkSpec.random(3, 4, 2, seed=0, population=2)
    assert (pop.n_out, pop.n_actions) == (4, 2)
    d = make_decision(pop, np.array([[3, 1, 0, 0]]), np.array([10]), np.array([0]), t0=0.0)
    assert energy_per_decision(d, pop, "dense-45nm")[0] == pytest.approx(192.0 * pj)


def test_planner_ops_known_answer_at_the_paper_qaoa():
    # 64 plans, 11 Z/ZZ terms, p=2 QAOA: 34 angles, 24 parameters; 500 shots, replan every 5.
    ops = planner_ops(64, 11, 34, 24, 500, 5)
    # per plan: scoring 19 m / 43 a, prior 3 m / 3 a, standardise 2 m / 4 a; per agent 12 m / 35 a.
    muls = (19 + 3 + 2) * 64 + 12 + 11 * 64 + 11 + 34 + 34 * 24 + (3 * 64 + 1) / 5
    adds = (43 + 3 + 4) * 64 + 35 + 11 * 64 + 34 * 24 + (500 + 6 * 64) / 5
    assert ops == pytest.approx({"muls": muls, "adds": adds, "reads": 11 * 64 + 34 * 24})
    assert ops == pytest.approx({"muls": 3151.6, "adds": 4931.8, "reads": 1520.0})
    e = 3151.6 * 3.7 + 4931.8 * 0.9 + 1520.0 * 5.0  # 23,699.54 pJ
    assert planner_energy_j(ops) == pytest.approx(e * 1e-12)
    assert QuantumPlanner(n_agents=2).classical_ops(500, 5) == pytest.approx(ops)
    with pytest.raises(ValidationError):
        planner_ops(64, 11, 34, 24, 500, 0)


def test_profiles_and_input_validation():
    spec = NetworkSpec.random(5, 8, 3, seed=0)
    for name in ("torch-lif", "nengo-cpu", "loihi-emu"):
        backend = load_backend(name)
        assert backend.kind == "neuromorphic"
        with backend.build(spec, 2) as r:
            with pytest.raises(ValidationError, match="shape"):
                r.decide(np.zeros((2, 4), np.float32))
            with pytest.raises(ValidationError, match="2 agents"):
                r.decide(np.zeros((3, 5), np.float32))
            with pytest.raises(ValidationError, match="NaN"):
                r.decide(np.full((2, 5), np.nan, np.float32))
            d = r.decide(np.zeros((2, 5), np.float32), raster=True)
            assert d.hidden_raster.shape == (2, 20, 8) and d.backend == name
    with pytest.raises(ConfigError):
        load_backend("no-such-backend")


def test_spec_validation_messages():
    spec = NetworkSpec.random(5, 8, 3, seed=0)
    with pytest.raises(ValidationError, match="w_out"):
        spec.replace(w_out=np.zeros((3, 7), np.float32)).validate()
    with pytest.raises(ValidationError, match="NaN"):
        spec.replace(b_out=np.array([np.nan, 0, 0], np.float32)).validate()
    with pytest.raises(ValidationError, match="tau_syn"):
        spec.replace(tau_syn=0.0).validate()
