"""A run with the observation split exports, loads with the same split, and ports exactly."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from qnm_hw.core.config import load_config
from qnm_hw.core.errors import FileFormatError
from qnm_hw.evaluation.bundle import export_bundle, load_bundle
from qnm_hw.evaluation.port import port_check
from qnm_hw.hybrid import HybridPolicy
from qnm_hw.hybrid.split import NETWORK_FIELDS, PLANNER_FIELDS
from tests.evaluation.port.bundle_reader import angles_from_manifest
from tests.hybrid.conftest import random_obs
from tests.runs.conftest import write_tiny


@pytest.fixture(scope="module")
def split_bundle(tmp_path_factory):
    """A tiny hybrid run with ``[quantum] observation = "split"`` (2 episodes), exported."""
    from qnm_hw.runs import driver as runs

    folder = tmp_path_factory.mktemp("split-run")
    cfg = load_config(
        config_file=write_tiny(folder / "tiny.toml", episodes=2),
        overrides={"out": str(folder / "run"), "quantum": {"observation": "split"}},
    )
    return export_bundle(runs.train(cfg), folder / "bundle")


def test_the_bundle_records_what_each_module_reads(split_bundle):
    b = load_bundle(split_bundle)
    seen = b.manifest["observation"]
    assert seen["mode"] == "split" and seen["network"] == list(NETWORK_FIELDS)
    assert seen["planner_cost"] == list(PLANNER_FIELDS)
    assert b.spec.n_in == b.manifest["network"]["n_in"] == 31
    assert b.planner_state["config"]["observation"] == "split"
    policy = HybridPolicy.from_bundle(b)  # the reader applies the same split
    obs = random_obs(2, seed=3)
    assert policy.network_inputs(obs, np.array([0, 1])).shape == (2, 31)
    assert policy.planner.split.mode == "split"


def test_the_code_free_angle_map_applies_the_split(split_bundle):
    b = load_bundle(split_bundle)
    planner = HybridPolicy.from_bundle(b).planner
    obs = random_obs(2, seed=4).astype(np.float64)
    obs[:, 9] = 0.75  # an obstacle at x+: the mask must still see it
    theta = np.asarray(b.planner_state["params"])
    for i in range(2):
        angles, feasible = angles_from_manifest(b.manifest["angle_map"], theta[i], obs[i])
        np.testing.assert_allclose(angles, planner.angles(obs)[i], atol=1e-12)
        np.testing.assert_array_equal(feasible, planner.prepare(obs).feasible[i])
    assert not planner.prepare(obs).feasible.all()


def test_porting_a_split_bundle_onto_the_reference_agrees_exactly(split_bundle, tmp_path):
    r = port_check(split_bundle, "aer-statevector", "torch-lif", episodes=2, out=tmp_path / "p")
    assert r.verdict == "pass" and r.report["action_agreement"] == 1.0
    assert r.report["decisions_compared"] > 0
    for d in r.report["deltas"].values():
        assert d["delta_mean"] == 0.0


def test_a_manifest_whose_fields_disagree_with_its_config_is_refused(split_bundle, tmp_path):
    copy = tmp_path / "bundle"
    shutil.copytree(split_bundle, copy)
    path = copy / "manifest.json"
    m = json.loads(path.read_text())
    m["observation"]["network"] = m["observation"]["network"][:-1]
    path.write_text(json.dumps(m))
    with pytest.raises(FileFormatError, match="observation fields differ"):
        load_bundle(copy)
