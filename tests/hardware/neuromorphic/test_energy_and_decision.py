"""Energy model known answers; decision explainability fields; profiles and input checks."""

import numpy as np
import pytest

from qnm_hw.core.errors import ConfigError, ValidationError
from qnm_hw.hardware.neuromorphic import NetworkSpec, load_backend
from qnm_hw.hardware.neuromorphic.backend import make_decision
from qnm_hw.hardware.neuromorphic.energy import ENERGY_CONSTANTS, energy_per_decision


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


def test_energy_known_answer():
    spec = NetworkSpec.random(3, 4, 2, seed=0)
    d = make_decision(spec, np.array([[3, 1]]), np.array([10]), np.array([0]), t0=0.0)
    c = ENERGY_CONSTANTS["loihi"]
    k = ENERGY_CONSTANTS["cpu_dense"]
    mac = k["fmul32"] + k["fadd32"] + k["sram_read32"]
    chip = c["synop"] * 10 * 2 + c["neuron_update"] * 6 * 20 + c["spike"] * 14
    assert energy_per_decision(d, spec, "loihi")[0] == pytest.approx(chip + mac * 3 * 4)
    on_chip = chip + c["synop"] * np.count_nonzero(spec.w_hidden) * 20
    assert energy_per_decision(d, spec, "loihi", input_path="chip")[0] == pytest.approx(on_chip)
    dense = (3 * 4 + 4 * 2) * mac
    assert energy_per_decision(d, spec, "cpu_dense")[0] == pytest.approx(dense)
    with pytest.raises(ValidationError):
        energy_per_decision(d, spec, "gpu")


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
