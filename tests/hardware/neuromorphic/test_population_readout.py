"""The population-coded readout: Q per action is its group's spike count, on every backend."""

import numpy as np
import pytest
from neuro_helpers import observations

from qnm_hw.core.errors import ValidationError
from qnm_hw.env.layout import ACTIONS, OBS_DIM, OBS_LAYOUT
from qnm_hw.hardware.neuromorphic import NetworkSpec, load_backend
from qnm_hw.hardware.neuromorphic.nir_io import read_spec, write_spec
from qnm_hw.spiking.guard import default_guard

XP = ACTIONS.index("x+")


def test_decode_sums_each_group():
    spec = NetworkSpec.random(3, 4, 2, seed=0, population=3, decode_scale=0.5)
    assert (spec.n_out, spec.n_actions) == (6, 2)
    counts = np.array([[1, 2, 3, 0, 0, 4]])
    np.testing.assert_allclose(spec.decode(counts), [[3.0, 2.0]])
    np.testing.assert_array_equal(spec.action_counts(counts), [[6, 4]])


def test_population_must_divide_the_output_layer():
    spec = NetworkSpec.random(3, 4, 2, seed=0)
    with pytest.raises(ValidationError, match="population"):
        spec.replace(population=4).validate()


def test_population_resolves_more_decisions_than_one_neuron_per_action():
    """Ties at the top (argmax decided by index order) become rarer with groups of 8."""
    x = observations(np.random.default_rng(0), 200)
    x = np.concatenate([x, np.zeros((200, 4), np.float32)], axis=1)
    ties = {}
    for pop in (1, 8):
        guard = default_guard(OBS_DIM + 4, population=pop)
        spec = NetworkSpec.random(OBS_DIM + 4, 128, 9, seed=2, guard=guard, population=pop)
        with load_backend("torch-lif").build(spec, len(x)) as r:
            q = np.sort(r.decide(x).q_values, axis=1)
        ties[pop] = float(np.mean(q[:, -1] == q[:, -2]))
    assert ties[8] < ties[1]


@pytest.mark.parametrize("backend", ["nengo-cpu", "loihi-emu"])
def test_backends_decode_the_same_readout(backend):
    spec = NetworkSpec.random(
        OBS_DIM, 32, 9, seed=3, guard=default_guard(OBS_DIM, population=4), population=4
    )
    x = observations(np.random.default_rng(1), 6)
    with load_backend("torch-lif").build(spec, 6) as a, load_backend(backend).build(spec, 6) as b:
        da, db = a.decide(x), b.decide(x)
    assert da.q_values.shape == db.q_values.shape == (6, 9)
    if backend == "nengo-cpu":  # Nengo is reproduced spike for spike
        np.testing.assert_array_equal(da.q_values, db.q_values)
    else:  # the emulator discretises; the decisions still mostly agree
        assert np.mean(da.actions == db.actions) >= 0.5


def test_guard_silences_the_whole_group():
    spec = NetworkSpec.random(
        OBS_DIM, 64, 9, seed=11, guard=default_guard(OBS_DIM, population=4), population=4
    )
    x = observations(np.random.default_rng(3), 10)
    x[:, OBS_LAYOUT["obstacle_proximity"].start] = 0.9  # an obstacle right ahead along x+
    with load_backend("torch-lif").build(spec, 10) as r:
        d = r.decide(x)
    assert np.all(d.spike_counts[:, XP] == 0) and not np.any(d.actions == XP)


def test_population_survives_nir(tmp_path):
    spec = NetworkSpec.random(
        OBS_DIM, 16, 9, seed=1, guard=default_guard(OBS_DIM, population=5), population=5
    )
    back = read_spec(write_spec(spec, tmp_path / "pop.nir"))
    assert back.population == 5 and back.n_actions == 9
    np.testing.assert_array_equal(back.guard.w_out, spec.guard.w_out)


# -- the dueling readout: a value group beside the action groups ------------------------------
def _dueling(pop=4, n_hidden=32, seed=3):
    guard = default_guard(OBS_DIM, population=pop, value_group=True)
    return NetworkSpec.random(
        OBS_DIM, n_hidden, 9, seed=seed, guard=guard, population=pop, value_group=True
    )


def test_dueling_decode_known_answer():
    spec = NetworkSpec.random(
        3, 4, 2, seed=0, population=2, value_group=True, decode_scale=0.5, value_scale=0.25
    )
    assert (spec.n_out, spec.n_actions) == (6, 2)
    counts = np.array([[1, 2, 3, 3, 10, 6]])  # A = [3, 6], V = 16
    # Q = 0.5 * (A - mean A) + 0.25 * V + offset 0 = [-0.75 + 4, 0.75 + 4]
    np.testing.assert_allclose(spec.decode(counts), [[3.25, 4.75]])
    np.testing.assert_array_equal(spec.action_counts(counts), [[3, 6]])


def test_dueling_decision_is_the_argmax_of_the_action_groups():
    spec = _dueling(n_hidden=64)
    x = observations(np.random.default_rng(5), 40)
    with load_backend("torch-lif").build(spec, 40) as r:
        d = r.decide(x)
    assert d.spike_counts.shape == (40, 9)  # the value group is no action
    np.testing.assert_array_equal(d.actions, np.argmax(d.spike_counts, axis=1))
    np.testing.assert_array_equal(d.actions, np.argmax(d.q_values, axis=1))


@pytest.mark.parametrize("backend", ["nengo-cpu", "loihi-emu"])
def test_dueling_runs_on_every_backend(backend):
    spec = _dueling()
    x = observations(np.random.default_rng(1), 6)
    with load_backend("torch-lif").build(spec, 6) as a, load_backend(backend).build(spec, 6) as b:
        da, db = a.decide(x), b.decide(x)
    assert db.q_values.shape == (6, 9)
    if backend == "nengo-cpu":
        np.testing.assert_array_equal(da.q_values, db.q_values)
    else:
        assert np.mean(da.actions == db.actions) >= 0.5


def test_guard_never_inhibits_the_value_group_and_dueling_survives_nir(tmp_path):
    spec = _dueling(pop=3)
    value_rows = spec.guard.w_out[spec.n_actions * 3 :]
    assert value_rows.shape[0] == 3 and not value_rows.any()
    x = observations(np.random.default_rng(3), 10)
    x[:, OBS_LAYOUT["obstacle_proximity"].start] = 0.9
    with load_backend("torch-lif").build(spec, 10) as r:
        d = r.decide(x)
    assert np.all(d.spike_counts[:, XP] == 0) and not np.any(d.actions == XP)
    back = read_spec(write_spec(spec.replace(value_scale=0.7), tmp_path / "duel.nir"))
    assert back.value_group and back.value_scale == pytest.approx(0.7)
    assert back.n_actions == 9
    np.testing.assert_array_equal(
        back.decode(np.ones((1, spec.n_out))),
        spec.replace(value_scale=0.7).decode(np.ones((1, spec.n_out))),
    )
