"""NIR export/import: round trip through nir.read, foreign graphs, hostile files."""

import pickle

import h5py
import nir
import numpy as np
import pytest
from neuro_helpers import observations

from qnm_hw.core.errors import FileFormatError
from qnm_hw.hardware.neuromorphic import NetworkSpec, load_backend
from qnm_hw.hardware.neuromorphic.nir_io import read_spec, to_graph, write_spec
from qnm_hw.spiking.guard import guard_for


def _node_arrays(node):
    return {k: v for k, v in node.to_dict().items() if isinstance(v, np.ndarray)}


def test_round_trip_through_nir_read(tmp_path):
    spec = NetworkSpec.random(
        41, 32, 9, seed=1, decode_scale=0.5, decode_offset=-1.0, guard=guard_for(41, 9)
    )
    path = write_spec(spec, tmp_path / "net.nir")
    written = to_graph(spec)
    graph = nir.read(path)
    assert set(graph.nodes) == set(written.nodes)
    assert sorted(graph.edges) == sorted(written.edges)
    for name, node in written.nodes.items():
        assert type(graph.nodes[name]) is type(node)
        a, b = _node_arrays(node), _node_arrays(graph.nodes[name])
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]), err_msg=f"{name}.{k}")
    assert graph.metadata == written.metadata
    assert graph.metadata["format_version"] == 2 and graph.metadata["steps"] == 20
    back = read_spec(path)
    for f in ("w_hidden", "b_hidden", "gain_hidden", "w_out", "b_out", "gain_out"):
        np.testing.assert_array_equal(getattr(back, f), getattr(spec, f))
    np.testing.assert_array_equal(back.guard.w_out, spec.guard.w_out)
    assert back.guard.labels == spec.guard.labels
    assert (back.tau_ref, back.min_voltage, back.decode_scale, back.decode_offset) == (
        0.002,
        0.0,
        0.5,
        -1.0,
    )
    x = observations(np.random.default_rng(0), 5)
    with (
        load_backend("torch-lif").build(spec, 5) as a,
        load_backend("torch-lif").build(back, 5) as b,
    ):
        np.testing.assert_array_equal(a.decide(x).q_values, b.decide(x).q_values)


def foreign_graph(rng, n_i=5, n_h=16, n_o=4):
    """A plain NIR chain as another tool writes it (no metadata, default node names)."""
    return nir.NIRGraph.from_list(
        nir.Input(input_type={"input": np.array([n_i])}),
        nir.Affine(
            rng.normal(0, 1, (n_h, n_i)).astype(np.float32),
            rng.normal(0, 0.2, n_h).astype(np.float32),
        ),
        nir.CubaLIF(
            tau_syn=np.full(n_h, 0.01),
            tau_mem=np.full(n_h, 0.02),
            r=np.full(n_h, 3.0),
            v_leak=np.full(n_h, 1.0),
            v_threshold=np.full(n_h, 1.2),
            w_in=np.full(n_h, 1.5),
        ),
        nir.Affine(rng.normal(0, 0.1, (n_o, n_h)).astype(np.float32), np.zeros(n_o, np.float32)),
        nir.CubaLIF(
            tau_syn=np.full(n_o, 0.01),
            tau_mem=np.full(n_o, 0.02),
            r=np.full(n_o, 1.0),
            v_leak=np.full(n_o, 1.1),
            v_threshold=np.full(n_o, 1.0),
        ),
        nir.Output(output_type={"output": np.array([n_o])}),
    )


def test_foreign_graph_runs_on_every_backend(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "foreign.nir"
    nir.write(path, foreign_graph(rng))
    spec = read_spec(path)
    # NIR semantics: no refractory period, no voltage floor; w_in and threshold folded into gain.
    assert spec.tau_ref == 0.0 and spec.min_voltage == -np.inf and spec.guard is None
    assert spec.dynamics == "nir-cubalif"  # a foreign graph means NIR's own dynamics
    np.testing.assert_allclose(spec.gain_hidden, 3.0 * 1.5 / 1.2, rtol=1e-6)
    x = rng.uniform(-1, 1, (20, 5)).astype(np.float32)
    counts = {}
    for b in ("torch-lif", "nengo-cpu", "loihi-emu"):
        with load_backend(b).build(spec, 20) as r:
            counts[b] = r.decide(x).spike_counts
    np.testing.assert_array_equal(counts["torch-lif"], counts["nengo-cpu"])
    assert counts["nengo-cpu"].sum() > 20
    assert np.mean(counts["loihi-emu"] == counts["nengo-cpu"]) >= 0.8


def _write_graph(tmp_path, mutate):
    spec = NetworkSpec.random(41, 8, 9, seed=2, guard=guard_for(41, 9))
    g = to_graph(spec)
    mutate(g)
    path = tmp_path / "bad.nir"
    nir.write(path, g)
    return path


def test_rejects_pickle_renamed(tmp_path):
    path = tmp_path / "evil.nir"
    path.write_bytes(pickle.dumps({"weights": [1, 2, 3]}))
    with pytest.raises(FileFormatError, match="not an HDF5"):
        read_spec(path)


def test_rejects_truncated(tmp_path):
    good = write_spec(
        NetworkSpec.random(41, 32, 9, seed=1, guard=guard_for(41, 9)), tmp_path / "good.nir"
    )
    data = good.read_bytes()
    path = tmp_path / "cut.nir"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(FileFormatError):
        read_spec(path)


def test_rejects_nan_weights(tmp_path):
    def nan(g):
        g.nodes["output_affine"].weight[0, 0] = np.nan

    with pytest.raises(FileFormatError, match="NaN"):
        read_spec(_write_graph(tmp_path, nan))


def test_rejects_wrong_shapes(tmp_path):
    path = tmp_path / "shape.nir"
    g = to_graph(NetworkSpec.random(41, 8, 9, seed=2))
    g.nodes["output_affine"] = nir.Affine(np.zeros((9, 7), np.float32), np.zeros(9, np.float32))
    nir.write(
        path, nir.NIRGraph(nodes=g.nodes, edges=g.edges, metadata=g.metadata, type_check=False)
    )
    with pytest.raises(FileFormatError):
        read_spec(path)


def test_rejects_unknown_node_and_external_link(tmp_path):
    def conv(g):
        g.nodes["hidden_affine"] = nir.Scale(scale=np.ones(41, np.float32))

    with pytest.raises(FileFormatError):
        read_spec(_write_graph(tmp_path, conv))
    path = write_spec(
        NetworkSpec.random(41, 8, 9, seed=1, guard=guard_for(41, 9)), tmp_path / "link.nir"
    )
    with h5py.File(path, "a") as f:
        f["node"]["secret"] = h5py.ExternalLink("/etc/passwd", "/")
    with pytest.raises(FileFormatError, match="ExternalLink"):
        read_spec(path)


def test_rejects_nonzero_reset_and_missing_file(tmp_path):
    def reset(g):
        g.nodes["hidden"].v_reset[:] = 0.5

    with pytest.raises(FileFormatError, match="v_reset"):
        read_spec(_write_graph(tmp_path, reset))
    with pytest.raises(FileFormatError, match="does not exist"):
        read_spec(tmp_path / "nope.nir")
