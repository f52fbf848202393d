"""Degraded hardware for robustness evaluations: drifted Aer devices, the fault kit's defects."""

from __future__ import annotations

import numpy as np
import pytest
from qiskit import QuantumCircuit

from qnm_hw.core import registry
from qnm_hw.core.errors import ConfigError
from qnm_hw.hardware import neuromorphic, quantum
from qnm_hw.hardware.neuromorphic.spec import NetworkSpec
from qnm_hw.hardware.quantum.devices import MAX_SCALED_ERROR, default_device, perturbed_device


def _profile(name: str, implementation: str, **options) -> str:
    registry.register_profile(name, implementation, options)
    return name


def test_perturbed_device_scales_every_error_and_leaves_the_original_alone():
    dev = default_device()
    before = dev.target["cx"][(0, 1)].error
    scaled = perturbed_device(dev, noise_scale=3.0, readout_drift=0.01)
    assert scaled.target["cx"][(0, 1)].error == pytest.approx(min(3 * before, MAX_SCALED_ERROR))
    assert dev.target["cx"][(0, 1)].error == before
    q0, s0 = dev.target.qubit_properties[0], scaled.target.qubit_properties[0]
    assert s0.t1 == pytest.approx(q0.t1 / 3) and s0.t2 == pytest.approx(q0.t2 / 3)
    flip = dev.confusions[:, 1, 0]
    np.testing.assert_allclose(scaled.confusions[:, 1, 0], np.minimum(3 * flip + 0.01, 0.5))
    np.testing.assert_allclose(scaled.confusions.sum(axis=1), 1.0)  # columns stay distributions


def _one_bit() -> QuantumCircuit:
    qc = QuantumCircuit(1, 1)
    qc.x(0)
    qc.measure(0, 0)
    return qc


def test_a_drifted_aer_device_is_noisier_but_reports_its_calibration():
    base = {"method": "density_matrix", "device": "default", "seed": 1}
    calm = quantum.load_backend(_profile("t-calm", "aer", **base))
    drift = quantum.load_backend(
        _profile("t-drift", "aer", **base, noise_scale=5.0, readout_drift=0.1)
    )
    p_calm = calm.probabilities(_one_bit())[0, 1]
    p_drift = drift.probabilities(_one_bit())[0, 1]
    assert p_drift < p_calm - 0.05, (p_calm, p_drift)
    # What mitigation reads is the calibrated confusion, not the drifted one: no recalibration.
    np.testing.assert_array_equal(calm.readout_confusions([0])[0], drift.readout_confusions([0])[0])


def test_drift_options_need_a_noisy_device():
    with pytest.raises(ConfigError, match="device 'none' simulates no noise"):
        _profile("t-bad-drift", "aer", device="none", noise_scale=2.0)


def test_quantum_outage_refuses_k_calls_of_every_period():
    name = _profile(
        "t-outage", "faulty-quantum", inner="aer-statevector", outage_calls=2, outage_period=5
    )
    backend = quantum.load_backend(name)
    refused = []
    for _ in range(10):
        try:
            backend.probabilities(_one_bit())
            refused.append(False)
        except RuntimeError as err:
            assert "injected outage" in str(err)
            refused.append(True)
    assert refused == [True, True, False, False, False] * 2 and backend.refused == 4


def test_the_fault_wrapper_restores_an_inner_only_rng_state():
    name = _profile("t-rng", "faulty-quantum", inner="aer-statevector")
    wrapped, plain = quantum.load_backend(name), quantum.load_backend("aer-statevector")
    plain.next_seed()
    wrapped.set_rng_state(plain.rng_state())  # a checkpoint written without the wrapper
    assert wrapped.inner.rng_state() == plain.rng_state()


def _decide(profile: str, spec: NetworkSpec, x: np.ndarray, n: int = 4, times: int = 1):
    runner = neuromorphic.load_backend(profile).build(spec, n)
    return [runner.decide(x) for _ in range(times)], runner


@pytest.fixture(scope="module")
def network():
    spec = NetworkSpec.random(10, 32, 9, seed=0, steps=10)
    # Strong inputs so the random network fires.
    spec = spec.replace(w_hidden=spec.w_hidden * 8, w_out=spec.w_out * 8)
    x = np.random.default_rng(0).random((4, 10)).astype(np.float32)
    return spec, x


def test_a_fault_wrapper_without_defects_decides_as_its_inner(network):
    spec, x = network
    (ref,), _ = _decide("torch-lif", spec, x)
    (clean,), _ = _decide(_profile("t-clean", "faulty-neuro", inner="torch-lif"), spec, x)
    np.testing.assert_array_equal(ref.spike_counts, clean.spike_counts)
    assert ref.spike_counts.sum() > 0


def test_dead_neurons_never_fire_and_the_defects_repeat_per_seed(network):
    spec, x = network
    dead = _profile("t-dead", "faulty-neuro", inner="torch-lif", neuron_dropout=1.0)
    (d,), _ = _decide(dead, spec, x)
    assert d.spike_counts.sum() == 0 and d.hidden_spikes.sum() == 0
    noisy = _profile("t-noisy", "faulty-neuro", inner="torch-lif", weight_noise=0.5, fault_seed=4)
    again = _profile("t-noisy2", "faulty-neuro", inner="torch-lif", weight_noise=0.5, fault_seed=4)
    (ref,), _ = _decide("torch-lif", spec, x)
    (a,), runner = _decide(noisy, spec, x)
    (b,), _ = _decide(again, spec, x)
    np.testing.assert_array_equal(a.spike_counts, b.spike_counts)
    assert (a.spike_counts != ref.spike_counts).any()
    runner.update_weights(spec)  # a synced network gets the same device defects
    np.testing.assert_array_equal(runner.decide(x).spike_counts, a.spike_counts)


def test_timing_jitter_reads_windows_early_or_late_within_k_steps(network):
    spec, x = network
    jitter = _profile("t-jitter", "faulty-neuro", inner="torch-lif", timing_jitter=3)
    decisions, runner = _decide(jitter, spec, x, times=30)
    # The same input decided again and again: the spike counts vary with the window read.
    assert len({int(d.spike_counts.sum()) for d in decisions}) > 1
    assert set(runner._windows) <= set(range(7, 14)) and len(runner._windows) > 3
    assert runner.spec.steps == spec.steps  # the network as given keeps its window
