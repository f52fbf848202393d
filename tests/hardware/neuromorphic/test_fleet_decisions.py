"""A fleet's decision on the torch runners goes by chunks of agents, with the one call's spikes."""

import numpy as np
import pytest
import torch
from neuro_helpers import observations

from qnm_hw.env.layout import OBS_LAYOUT
from qnm_hw.hardware.neuromorphic import NetworkSpec, load_backend
from qnm_hw.hardware.neuromorphic.torch_lif import DECIDE_CHUNK_ROWS
from qnm_hw.spiking.guard import guard_for

N = 300  # chunks of 128, 128 and 44 agents


@pytest.mark.parametrize("profile", ["torch-lif", "loihi-twin"])
def test_fleet_decision_by_chunks_equals_one_window_call(profile):
    spec = NetworkSpec.random(41, 64, 9, seed=4, guard=guard_for(41, 9))
    rng = np.random.default_rng(4)
    x = observations(rng, N)
    near = OBS_LAYOUT["obstacle_proximity"].start + rng.integers(0, 6, N // 3)
    x[np.arange(N // 3), near] = 0.95  # a third of the fleet close to an obstacle: the guard fires
    runner = load_backend(profile).build(spec, N)
    calls = []
    window = runner.dynamics.window

    def spy(p, rows, *args, **kwargs):
        calls.append(len(rows))
        return window(p, rows, *args, **kwargs)

    runner.dynamics.window = spy
    dec = runner.decide(x, raster=True)
    assert calls == [DECIDE_CHUNK_ROWS, DECIDE_CHUNK_ROWS, N - 2 * DECIDE_CHUNK_ROWS]
    with torch.no_grad():  # the whole fleet in one window call
        whole = window(
            runner._params, torch.from_numpy(x).to(runner._dtype), runner.spec, record=True
        )
    np.testing.assert_array_equal(dec.spike_counts, whole.out_counts.numpy())
    np.testing.assert_array_equal(dec.hidden_spikes, whole.hidden_counts.sum(1).numpy())
    np.testing.assert_array_equal(dec.guard_spikes, whole.guard_counts.sum(1).numpy())
    np.testing.assert_array_equal(dec.hidden_raster, whole.hidden_raster.numpy().astype(np.uint8))
    assert dec.spike_counts.sum() > N and dec.guard_spikes.sum() > 0  # not silent networks
    runner.close()
