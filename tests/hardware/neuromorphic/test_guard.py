"""The safety guard silences unsafe actions on every backend."""

import numpy as np
import pytest
from neuro_helpers import observations

from qnm_hw.env.layout import ACTIONS, DIRECTION_ACTIONS, DIRECTIONS, OBS_LAYOUT
from qnm_hw.hardware.neuromorphic import NetworkSpec, load_backend
from qnm_hw.spiking.guard import default_guard, safe_speed_threshold

XP = ACTIONS.index("x+")


def tempting_spec():
    """A network that picks x+ most of the time when unguarded."""
    spec = NetworkSpec.random(41, 64, 9, seed=11)
    w_out = spec.w_out.copy()
    w_out[XP] = np.abs(w_out[XP]) * 2.0
    b_out = spec.b_out.copy()
    b_out[XP] = 1.3
    return spec.replace(w_out=w_out, b_out=b_out)


def test_default_guard_mapping():
    g = default_guard(41)
    assert g.n_guard == 18
    hit = g.inhibits()
    for k, d in enumerate(DIRECTIONS):
        rows = [i for i, lab in enumerate(g.labels) if lab.endswith(":" + d)]
        for i in rows:
            assert set(np.flatnonzero(hit[:, i])) == {DIRECTION_ACTIONS[k]}
        obst = OBS_LAYOUT["obstacle_proximity"].start + k
        assert any(g.w_in[i, obst] == 1 for i in rows)
    with pytest.raises(Exception, match="observation"):
        default_guard(10)
    # With a population readout a guard neuron inhibits its action's whole group.
    hit = default_guard(41, population=3).inhibits()
    assert hit.shape == (27, 18)
    for i in range(18):
        a = DIRECTION_ACTIONS[i // 3]
        assert set(np.flatnonzero(hit[:, i])) == {3 * a, 3 * a + 1, 3 * a + 2}


@pytest.mark.parametrize("backend", ["torch-lif", "nengo-cpu", "loihi-emu"])
@pytest.mark.parametrize("source", ["obstacle_proximity", "nofly_proximity", "velocity"])
def test_high_proximity_blocks_action(backend, source):
    raw = tempting_spec()
    x = observations(np.random.default_rng(3), 30)
    with load_backend("torch-lif").build(raw, 30) as r:
        unguarded = r.decide(x).actions
    assert np.mean(unguarded == XP) > 0.5  # without the guard, x+ is the favourite
    # The x+ component: obstacle / no-fly zone adjacent (proximity 0.9 > 0.6), or flying x+ at
    # 97% of v_max (> 0.9).
    x[:, OBS_LAYOUT[source].start] = 0.97 if source == "velocity" else 0.9
    spec = raw.with_guard(default_guard(41))
    with load_backend(backend).build(spec, 30) as r:
        d = r.decide(x)
    assert not np.any(d.actions == XP)
    assert np.all(d.spike_counts[:, XP] == 0)
    assert np.all(d.guard_spikes > 0)


def test_safe_speed_guard_blocks_a_repeat_at_v_safe_only():
    """Known answers of the threshold; at v_max 3, v_safe 1 flying x+ at speed 1 (velocity 1/3)
    blocks repeating x+, as it would end the step at speed 2; at rest x+ stays the favourite."""
    assert safe_speed_threshold(3, 1) == pytest.approx(1 / 6)
    assert safe_speed_threshold(2, 1) == pytest.approx(0.25)
    assert safe_speed_threshold(3, 3) == pytest.approx(5 / 6)  # v_safe = v_max: overspeed only
    with pytest.raises(Exception, match="v_safe"):
        safe_speed_threshold(3, 0)
    spec = tempting_spec().with_guard(
        default_guard(41, velocity_threshold=safe_speed_threshold(3, 1))
    )
    x = observations(np.random.default_rng(3), 30)
    x[:, OBS_LAYOUT["velocity"]] = 0.0
    with load_backend("torch-lif").build(spec, 30) as r:
        assert np.mean(r.decide(x).actions == XP) > 0.5
        x[:, OBS_LAYOUT["velocity"].start] = 1 / 3
        d = r.decide(x)
    assert not np.any(d.actions == XP) and np.all(d.spike_counts[:, XP] == 0)
