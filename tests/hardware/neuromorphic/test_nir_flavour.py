"""The NIR flavour: a reader that follows the NIR graph alone (nirtorch) reproduces its decisions.

The reader (:mod:`qnm_hw.testing.nir_reader`) reads the file with ``nir.read``, drops the graph's
metadata and executes it with ``nirtorch.nir_to_torch`` and NIR's own equations (forward Euler,
no refractory period).
"""

import numpy as np
import pytest
from neuro_helpers import observations, teacher

from qnm_hw.env.layout import OBS_LAYOUT
from qnm_hw.hardware.neuromorphic import NetworkSpec, load_backend
from qnm_hw.hardware.neuromorphic.dynamics import NIRCubaLIF
from qnm_hw.hardware.neuromorphic.nir_io import read_spec, write_spec
from qnm_hw.spiking.guard import guard_for
from qnm_hw.spiking.learner import margin_finetune

nir = pytest.importorskip("nir")
pytest.importorskip("nirtorch")
from qnm_hw.testing.nir_reader import nirtorch_decisions  # noqa: E402


@pytest.fixture(scope="module")
def flavour_net():
    """A NIR-flavour network trained through the learner (margin fine-tune on NIR dynamics)."""
    rng = np.random.default_rng(11)
    train, test = observations(rng, 384), observations(rng, 200)
    near = rng.random(len(test)) < 0.3  # the guard must act in some decisions
    test[near, OBS_LAYOUT["obstacle_proximity"].start] = 0.95
    rng_c = np.random.default_rng(12)
    spec = NetworkSpec.random(41, 64, 9, seed=5, guard=guard_for(41, 9))
    spec = spec.replace(c_out=rng_c.normal(0, 0.3, 9).astype(np.float32))
    spec = margin_finetune(
        spec.with_guard(spec.guard), train, teacher(train), iters=60, dynamics=NIRCubaLIF()
    )
    return spec, test


def test_flavour_states_nir_dynamics(flavour_net, tmp_path):
    spec, _ = flavour_net
    assert (spec.dynamics, spec.tau_ref, spec.min_voltage) == ("nir-cubalif", 0.0, -np.inf)
    back = read_spec(write_spec(spec, tmp_path / "net.nir"))
    assert back.dynamics == "nir-cubalif"
    assert nir.read(str(tmp_path / "net.nir")).metadata["dynamics"] == "nir-cubalif"


def test_nirtorch_reading_the_graph_alone_reproduces_decisions(flavour_net, tmp_path):
    spec, x = flavour_net
    path = write_spec(spec, tmp_path / "net.nir")
    with load_backend("nir-cubalif").build(spec, len(x)) as runner:
        ours = runner.decide(x).actions
    theirs = nirtorch_decisions(path, x)
    agreement = float(np.mean(ours == theirs))
    assert np.mean(ours == teacher(x)) > 0.3  # a trained policy, not a constant
    assert agreement >= 0.98, agreement


def test_nengo_lif_network_is_not_what_a_nir_reader_sees(flavour_net, tmp_path):
    """The contrast that makes the flavour necessary: Nengo's LIF (refractory, ZOH) differs."""
    spec, x = flavour_net
    nengo_flavour = margin_finetune(
        NetworkSpec.random(41, 64, 9, seed=5, guard=guard_for(41, 9)),
        x[:100],
        teacher(x[:100]),
        iters=30,
    )
    path = write_spec(nengo_flavour, tmp_path / "nengo.nir")
    with load_backend("torch-lif").build(nengo_flavour, len(x)) as runner:
        ours = runner.decide(x).actions
    assert np.mean(ours == nirtorch_decisions(path, x)) < 0.98
