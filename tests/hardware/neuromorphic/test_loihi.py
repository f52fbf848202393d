"""The Loihi emulator (nengo-loihi, target "sim") against Nengo, and the hardware profile."""

import numpy as np
import pytest
from neuro_helpers import observations, teacher

from qnm_hw.core.errors import BackendUnavailable, ConfigError
from qnm_hw.core.registry import load_profile
from qnm_hw.hardware.neuromorphic import NetworkSpec, load_backend
from qnm_hw.hardware.neuromorphic.loihi import LoihiBackend, LoihiOptions
from qnm_hw.hardware.neuromorphic.numpy_lif import numpy_window
from qnm_hw.spiking.guard import guard_for
from qnm_hw.spiking.learner import margin_finetune


@pytest.fixture(scope="module")
def trained():
    """A decisive network: the teacher policy distilled with spike margins (held-out split)."""
    rng = np.random.default_rng(7)
    train, test = observations(rng, 512), observations(rng, 200)
    spec = margin_finetune(
        NetworkSpec.random(41, 128, 9, seed=1, guard=guard_for(41, 9)),
        train,
        teacher(train),
        iters=250,
        margin=3.0,
    )
    return spec, test


def _emulate(spec, x, **opts):
    backend = LoihiBackend(load_profile("loihi-emu"), LoihiOptions(**opts))
    with backend.build(spec, 10) as r:
        return np.concatenate([r.decide(x[i : i + 10]).spike_counts for i in range(0, len(x), 10)])


def test_emulator_agrees_with_nengo_on_held_out(trained):
    spec, x = trained
    ref = numpy_window(spec, x)[0]  # == Nengo (test_equivalence)
    assert np.mean(np.argmax(ref, 1) == teacher(x)) > 0.4  # it learned the teacher, beyond chance
    counts = _emulate(spec, x)
    agreement = np.mean(np.argmax(counts, 1) == np.argmax(ref, 1))
    assert agreement >= 0.9, agreement


@pytest.mark.slow
def test_mapping_beats_naive(trained):
    spec, x = trained
    ref = np.argmax(numpy_window(spec, x)[0], 1)
    naive = np.mean(np.argmax(_emulate(spec, x, input_mode="node", guard_fanout=1), 1) == ref)
    ours = np.mean(np.argmax(_emulate(spec, x), 1) == ref)
    assert ours > naive + 0.2, (naive, ours)


def test_emulator_is_discretised_and_reused():
    spec = NetworkSpec.random(41, 32, 9, seed=2, guard=guard_for(41, 9))
    with load_backend("loihi-emu").build(spec, 3) as r:
        assert r.sim.sims["emulator"].block_info.dtype == np.int32  # integer Loihi state
        x = observations(np.random.default_rng(0), 3)
        a, b = r.decide(x), r.decide(x)
        np.testing.assert_array_equal(a.spike_counts, b.spike_counts)  # reset between decisions
        assert a.latency_ms > 0


def test_loihi_hardware_needs_nxsdk():
    with pytest.raises(BackendUnavailable, match=r"NxSDK.*nxsdk"):
        load_backend("loihi")
    avail = LoihiBackend.availability(LoihiOptions(target="loihi"))
    assert not avail.ok and "loihi-emu" in avail.reason


def test_loihi_rejects_other_dt():
    backend = LoihiBackend(load_profile("loihi-emu"), LoihiOptions(dt=0.0005))
    with pytest.raises(ConfigError, match="dt"):
        backend.build(NetworkSpec.random(5, 8, 3, seed=0), 1)
