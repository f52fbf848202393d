"""Hardware-aware training: the learner trains through what the chosen backend executes."""

import json

import pytest

from qnm_hw.core.errors import ConfigError
from qnm_hw.core.registry import load_profile
from qnm_hw.evaluation.bundle import load_bundle
from qnm_hw.hardware.neuromorphic import load_backend
from qnm_hw.hardware.neuromorphic.loihi import LoihiBackend, LoihiOptions


def test_backends_declare_their_dynamics():
    assert load_backend("nengo-cpu").dynamics().name == "nengo-lif"
    assert load_backend("torch-lif").dynamics().name == "nengo-lif"
    assert load_backend("loihi-emu").dynamics().name == "loihi"
    assert load_backend("loihi-twin").dynamics().name == "loihi"
    assert load_backend("nir-cubalif").dynamics().name == "nir-cubalif"
    node = LoihiBackend(load_profile("loihi-emu"), LoihiOptions(input_mode="node"))
    with pytest.raises(ConfigError, match="no differentiable twin"):
        node.dynamics()


def test_run_on_loihi_emu_trains_through_its_twin(cli, tiny_config, tmp_path):
    out, bundle = tmp_path / "run", tmp_path / "bundle"
    cfg = str(tiny_config(neuro="loihi-emu", episodes=1))
    r = cli("train", "--config", cfg, "--out", str(out))
    assert r.code == 0, r.stderr
    r = cli("export", "--run", str(out), "--out", str(bundle))
    assert r.code == 0, r.stderr
    b = load_bundle(bundle)
    assert b.spec.dynamics == "loihi"  # stated in the NIR file ...
    manifest = json.loads((bundle / "manifest.json").read_text())
    assert manifest["network"]["dynamics"] == "loihi"  # ... and in the manifest
