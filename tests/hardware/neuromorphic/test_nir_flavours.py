"""NIR flavours and the portable dynamics: the decision in the graph, files for other readers.

The outside readers themselves run in tests/evaluation/port/test_bundle_nir_readers.py (slow,
each in its own environment); here: what qnm-hw writes and reads back.
"""

import h5py
import nir
import numpy as np
import pytest
import torch
from neuro_helpers import observations

from qnm_hw.core.errors import FileFormatError, UserError
from qnm_hw.env.layout import OBS_LAYOUT
from qnm_hw.hardware.neuromorphic import NetworkSpec, load_backend
from qnm_hw.hardware.neuromorphic.dynamics import NIRPortable, NIRPortableZero, window_params
from qnm_hw.hardware.neuromorphic.nir_flavours import FLAVOURS, PORTABLE_DYNAMICS
from qnm_hw.hardware.neuromorphic.nir_io import read_spec, to_graph, write_spec
from qnm_hw.spiking.guard import guard_for

READER_FLAVOURS = [name for name, f in FLAVOURS.items() if f.build is not None]


def _spec(dynamics="nir-portable", **kw):
    """A population-8 dueling network with a guard and Affine offsets, conformed to dynamics."""
    spec = NetworkSpec.random(
        41,
        32,
        9,
        seed=3,
        population=8,
        value_group=True,
        guard=guard_for(41, 9, population=8, value_group=True),
        **kw,
    )
    rng = np.random.default_rng(4)
    spec = spec.replace(c_out=rng.normal(0, 0.3, spec.n_out).astype(np.float32))
    if dynamics in PORTABLE_DYNAMICS:
        return (NIRPortable() if dynamics == "nir-portable" else NIRPortableZero()).conform(spec)
    return spec


def _inputs(n=120):
    x = observations(np.random.default_rng(5), n)
    x[: n // 3, OBS_LAYOUT["obstacle_proximity"].start] = 0.95  # some the guard acts on
    return x


def _decide(profile, spec, x):
    with load_backend(profile).build(spec, len(x)) as runner:
        return runner.decide(x)


def test_portable_dynamics_known_answer_subtract_and_zero():
    """tau_rc = tau_syn = dt: v = gain * u each step, so 2.5 -> 2 spikes (subtract) or 1 (zero)."""
    spec = NetworkSpec.random(2, 1, 1, seed=0)
    spec = spec.replace(
        w_hidden=np.array([[1.0, 0.0]], np.float32),
        gain_hidden=np.array([2.5], np.float32),
        b_hidden=np.zeros(1, np.float32),
        w_out=np.zeros((1, 1), np.float32),
        b_out=np.zeros(1, np.float32),
        tau_rc=0.001,
        tau_syn=0.001,
        steps=10,
    )
    x = np.array([[1.0, 0.0]], np.float32)
    for d, per_step in ((NIRPortable(), 2), (NIRPortableZero(), 1)):
        r = d.window(window_params(d.conform(spec)), torch.from_numpy(x).double(), spec)
        assert r.hidden_counts.item() == per_step * 10


@pytest.mark.parametrize("dynamics", PORTABLE_DYNAMICS)
@pytest.mark.parametrize("flavour", ["standard", "neurons", *READER_FLAVOURS])
def test_every_flavour_reads_back_to_the_same_decisions(dynamics, flavour, tmp_path):
    spec, x = _spec(dynamics), _inputs()
    ours = _decide(dynamics, spec, x)
    back = read_spec(write_spec(spec, tmp_path / "net.nir", flavour))
    assert (back.dynamics, back.population, back.value_group) == (dynamics, 8, True)
    theirs = _decide(dynamics, back, x)
    np.testing.assert_array_equal(theirs.actions, ours.actions)
    np.testing.assert_array_equal(theirs.spike_counts, ours.spike_counts)
    assert len(set(ours.actions)) > 1  # not a constant answer
    assert 0 < np.count_nonzero(ours.guard_spikes) < len(x)  # the guard acts, not always
    assert nir.read(str(tmp_path / "net.nir")).metadata["flavour"] == flavour


def test_standard_file_holds_the_decision_and_the_biases_in_affines(tmp_path):
    """Output = the 9 action groups' sums (value group dropped); guard bias in its Affine."""
    spec = _spec("nir-cubalif")
    g = to_graph(spec)
    readout = g.nodes["readout"].weight
    assert readout.shape == (9, 80) and g.nodes["out"].output_type["output"].tolist() == [9]
    assert readout[2, 16:24].tolist() == [1.0] * 8 and readout.sum() == 72  # no value group
    assert ("output", "readout") in g.edges and ("readout", "out") in g.edges
    assert np.all(g.nodes["guard"].v_leak == 0) and np.any(g.nodes["guard_affine"].bias != 0)
    # nir-cubalif's bias acts on the voltage (unfiltered): it stays v_leak; the portable
    # dynamics pass it through the synapse, so it is the Affine's and v_leak is 0.
    assert np.array_equal(g.nodes["hidden"].v_leak, spec.b_hidden)
    portable = to_graph(_spec("nir-portable"))
    assert np.all(portable.nodes["hidden"].v_leak == 0)
    assert np.all(portable.nodes["output"].v_leak == 0)
    x = _inputs()
    back = read_spec(write_spec(spec, tmp_path / "net.nir"))
    np.testing.assert_array_equal(
        _decide("nir-cubalif", back, x).actions, _decide("nir-cubalif", spec, x).actions
    )


def test_reader_flavours_are_one_chain_and_sinabs_loads_in_nir_1_0_4(tmp_path):
    spec = _spec()
    for name in READER_FLAVOURS:
        g = to_graph(spec, name)
        order = [a for a, _ in g.edges] + [g.edges[-1][1]]
        assert order[0] == "input" and order[-2:] == ["readout", "output"], name
        assert len(g.edges) == len(g.nodes) - 1, name  # a chain: no side branch
        n_guard = [n.tau_syn for n in g.nodes.values() if isinstance(n, nir.CubaLIF)]
        if name != "sinabs":
            assert len(n_guard[0]) == spec.n_hidden + spec.n_guard  # guard joined layer 1
    assert not any(isinstance(n, nir.CubaLIF) for n in to_graph(spec, "sinabs").nodes.values())
    path = write_spec(spec, tmp_path / "sinabs.nir", "sinabs")
    with h5py.File(path) as f:
        assert not any("v_reset" in node for node in f["node"]["nodes"].values())


def test_unknown_flavour_and_wrong_dynamics_are_refused_before_writing(tmp_path):
    with pytest.raises(UserError, match="unknown NIR flavour 'bogus'.*standard, neurons"):
        write_spec(_spec(), tmp_path / "a.nir", "bogus")
    with pytest.raises(UserError, match="--neuro nir-portable"):
        write_spec(_spec("nengo-lif"), tmp_path / "b.nir", "rockpool")
    assert not list(tmp_path.iterdir())


def test_a_reader_flavour_file_that_means_something_else_is_refused(tmp_path):
    """Weights are free; a v_leak, a time constant or the readout the flavour fixes is not."""
    path = write_spec(_spec(), tmp_path / "net.nir", "rockpool")
    with h5py.File(path, "a") as f:
        f["node"]["nodes"]["l2"]["v_leak"][0] = 0.5
    with pytest.raises(FileFormatError, match="not the rockpool-flavour graph.*l2.v_leak"):
        read_spec(path)


def test_a_foreign_readout_gives_the_population_and_a_wrong_one_is_refused(tmp_path):
    g = to_graph(_spec("nir-cubalif"))
    g.metadata = {}  # a foreign graph: only the readout says how outputs group
    nir.write(tmp_path / "foreign.nir", g)
    back = read_spec(tmp_path / "foreign.nir")
    assert (back.population, back.value_group, back.n_actions) == (8, True, 9)
    w = g.nodes["readout"].weight.copy()
    w[0, 0] = 0.0
    g.nodes["readout"] = nir.Linear(weight=w)
    nir.write(tmp_path / "bad.nir", g)
    with pytest.raises(FileFormatError, match="readout.*is not a readout"):
        read_spec(tmp_path / "bad.nir")
