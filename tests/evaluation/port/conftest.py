"""One tiny trained hybrid run and its bundle, shared by every port test."""

from __future__ import annotations

import shutil

import pytest
import torch

from qnm_hw.core.config import load_config
from tests.runs.conftest import write_tiny


@pytest.fixture(scope="session")
def trained_run(tmp_path_factory):
    """A tiny hybrid run (aer-statevector + torch-lif, 2 episodes)."""
    from qnm_hw.runs import driver as runs

    torch.set_num_threads(1)
    folder = tmp_path_factory.mktemp("port-run")
    cfg = load_config(
        config_file=write_tiny(folder / "tiny.toml", episodes=2),
        overrides={"out": str(folder / "run")},
    )
    return runs.train(cfg)


@pytest.fixture(scope="session")
def exported(trained_run, tmp_path_factory):
    """The run exported as a bundle (never modified: copy it with ``bundle_copy``)."""
    from qnm_hw.evaluation.bundle import export_bundle

    return export_bundle(trained_run, tmp_path_factory.mktemp("bundles") / "policy")


@pytest.fixture
def bundle_copy(exported, tmp_path):
    """A private copy of the exported bundle."""
    dst = tmp_path / "bundle"
    shutil.copytree(exported, dst)
    return dst


def ibm_fake_profile(folder):
    """An ibm-runtime profile in local testing mode on a 7-qubit fake device."""
    path = folder / "ibm-fake.toml"
    path.write_text(
        'name = "ibm-fake"\nkind = "quantum"\nimplementation = "ibm-runtime"\n'
        'description = "local testing mode"\n[options]\nlocal_fake_backend = "FakeNairobiV2"\n'
        'mode = "job"\nshots = 100\nseed = 3\n'
    )
    return path
