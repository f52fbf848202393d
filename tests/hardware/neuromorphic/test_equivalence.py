"""torch-lif and the numpy LIF reproduce Nengo's spike trains step for step."""

import numpy as np
import pytest
from neuro_helpers import observations

from qnm_hw.env.layout import OBS_LAYOUT
from qnm_hw.hardware.neuromorphic import NetworkSpec, load_backend
from qnm_hw.hardware.neuromorphic.nengo_cpu import NengoRunner
from qnm_hw.hardware.neuromorphic.numpy_lif import numpy_window
from qnm_hw.spiking.guard import guard_for


@pytest.fixture(scope="module")
def nengo_runner_factory():
    made = []

    def make(spec, n):
        r = load_backend("nengo-cpu").build(spec, n)
        made.append(r)
        return r

    yield make
    for r in made:
        r.close()


@pytest.mark.parametrize("seed,n_in", [(1, 41), (2, 41), (3, 7)])
def test_torch_and_numpy_equal_nengo(seed, n_in, nengo_runner_factory):
    spec = NetworkSpec.random(n_in, 64, 9, seed=seed, guard=guard_for(n_in, 9))
    assert (spec.guard is not None) == (n_in == 41)
    rng = np.random.default_rng(seed)
    ng = nengo_runner_factory(spec, 10)
    tl = load_backend("torch-lif").build(spec, 10)
    total = 0
    for _ in range(3):
        x = observations(rng, 10, n_in)
        dn, dt = ng.decide(x, raster=True), tl.decide(x, raster=True)
        np.testing.assert_array_equal(dt.spike_counts, dn.spike_counts)
        np.testing.assert_array_equal(dt.hidden_raster, dn.hidden_raster)
        np.testing.assert_array_equal(dt.guard_spikes, dn.guard_spikes)
        np.testing.assert_array_equal(numpy_window(spec, x)[0], dn.spike_counts)
        np.testing.assert_array_equal(dt.actions, dn.actions)
        total += dn.spike_counts.sum()
    assert total > 50  # the comparison is not between silent networks


@pytest.mark.slow
def test_float32_agrees_99(nengo_runner_factory):
    from qnm_hw.core.registry import load_profile
    from qnm_hw.hardware.neuromorphic.torch_lif import TorchLIFBackend, TorchLIFOptions

    spec = NetworkSpec.random(41, 128, 9, seed=4, guard=guard_for(41, 9))
    rng = np.random.default_rng(4)
    x = observations(rng, 200)
    ng = nengo_runner_factory(spec, 200)
    f32 = TorchLIFBackend(load_profile("torch-lif"), TorchLIFOptions(dtype="float32")).build(
        spec, 200
    )
    dn, d32 = ng.decide(x), f32.decide(x)
    assert np.mean(dn.spike_counts == d32.spike_counts) >= 0.99
    assert np.mean(dn.actions == d32.actions) >= 0.99


def test_update_weights_in_place(nengo_runner_factory):
    spec = NetworkSpec.random(41, 64, 9, seed=5, guard=guard_for(41, 9))
    x = observations(np.random.default_rng(5), 10)
    ng = nengo_runner_factory(spec, 10)
    tl = load_backend("torch-lif").build(spec, 10)
    before = ng.decide(x).spike_counts
    sim_id = id(ng.sim)
    new = spec.replace(w_out=spec.w_out * 3.0, b_out=spec.b_out + 0.3).with_guard(spec.guard)
    ng.update_weights(new)
    tl.update_weights(new)
    after_n, after_t = ng.decide(x).spike_counts, tl.decide(x).spike_counts
    assert id(ng.sim) == sim_id  # no rebuild
    assert not np.array_equal(before, after_n)
    np.testing.assert_array_equal(after_n, after_t)
    # Decisions are independent: the same input gives the same answer again.
    np.testing.assert_array_equal(ng.decide(x).spike_counts, after_n)


def test_stacked_weights_rewrite_in_place_through_zeros(nengo_runner_factory):
    """The stacked network's block-diagonal weights keep every entry, so zeros can come back."""
    spec = NetworkSpec.random(41, 64, 9, seed=6, guard=guard_for(41, 9))
    x = observations(np.random.default_rng(6), 10)
    ng = nengo_runner_factory(spec, 10)
    tl = load_backend("torch-lif").build(spec, 10)
    w = spec.w_hidden.copy()
    w[:, ::2] = 0.0
    for new in (spec.replace(w_hidden=w), spec.replace(w_hidden=spec.w_hidden * 1.5)):
        new = new.with_guard(spec.guard)
        ng.update_weights(new)
        tl.update_weights(new)
        dn, dt = ng.decide(x, raster=True), tl.decide(x, raster=True)
        np.testing.assert_array_equal(dn.spike_counts, dt.spike_counts)
        np.testing.assert_array_equal(dn.hidden_raster, dt.hidden_raster)
    assert dn.spike_counts.sum() > 50


def test_stacked_network_equals_one_ensemble_per_agent():
    """Known answer: the stacked layout is the per-agent network, spike for spike (c != 0 too)."""
    base = NetworkSpec.random(41, 64, 9, seed=7, guard=guard_for(41, 9))
    rng = np.random.default_rng(7)
    spec = base.replace(
        c_hidden=rng.normal(0, 0.5, base.n_hidden).astype(np.float32),
        c_out=rng.normal(0, 0.5, base.n_out).astype(np.float32),
    ).with_guard(base.guard)
    x = observations(rng, 6)
    x[::2, OBS_LAYOUT["obstacle_proximity"].start] = 0.9  # half the agents next to an obstacle
    stacked = NengoRunner(spec, 6, "nengo-cpu", 0)
    per_agent = NengoRunner(spec, 6, "nengo-cpu", 0, stacked=False)
    assert len(stacked._groups) == 1 and len(per_agent._groups) == 6
    new = spec.replace(w_out=spec.w_out * 2.0, c_out=spec.c_out - 0.2).with_guard(spec.guard)
    for s in (None, new):
        if s is not None:
            stacked.update_weights(s)
            per_agent.update_weights(s)
        a, b = stacked.decide(x, raster=True), per_agent.decide(x, raster=True)
        np.testing.assert_array_equal(a.spike_counts, b.spike_counts)
        np.testing.assert_array_equal(a.hidden_raster, b.hidden_raster)
        np.testing.assert_array_equal(a.guard_spikes, b.guard_spikes)
        assert a.spike_counts.sum() > 50 and np.all(a.guard_spikes[::2] > 0)
    stacked.close()
    per_agent.close()
