"""The profiles, presets and calibration data ship inside the wheel and resolve from it."""

import json
import shutil
import subprocess
import sys
import zipfile

from tests.conftest import ROOT


def _source_copy(dst):
    """What the build reads (pyproject, README, the package), copied away from the checkout.

    setuptools writes ``qnm_hw.egg-info`` and ``build/`` beside ``pyproject.toml``; built in
    the checkout they would shadow the editable install's entry points later.
    """
    dst.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, dst / name)
    junk = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    shutil.copytree(ROOT / "qnm_hw", dst / "qnm_hw", ignore=junk)
    return dst


def test_profiles_and_presets_resolve_from_a_built_wheel(tmp_path):
    before = sorted(p.name for p in ROOT.iterdir())
    src = _source_copy(tmp_path / "src")
    build = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            str(src),
            "--no-deps",
            "--no-build-isolation",
            "-v",  # shows the build backend's warnings
            "-w",
            str(tmp_path),
        ],
        check=True,
        capture_output=True,
        text=True,
    )
    # The licence is an SPDX expression, so setuptools has nothing to deprecate at install.
    assert "deprecated" not in build.stdout + build.stderr
    # The checkout is untouched: no egg-info or build/ left beside its pyproject.toml.
    assert sorted(p.name for p in ROOT.iterdir()) == before
    (wheel,) = tmp_path.glob("qnm_hw-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        (meta,) = [n for n in zf.namelist() if n.endswith(".dist-info/METADATA")]
        assert "License-Expression: Apache-2.0" in zf.read(meta).decode()
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as zf:
        zf.extractall(site)
    probe = (
        "import json; from qnm_hw.core.registry import list_profiles; "
        "from qnm_hw.core.config import load_config; "
        "print(json.dumps({'profiles': [p.name for p in list_profiles()], "
        "'sources': [p.source for p in list_profiles()], 'paper': load_config('paper').preset}))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe],
        check=True,
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={"PYTHONPATH": str(site), "PATH": ""},
    )
    data = json.loads(out.stdout)
    assert {
        "aer-statevector",
        "aer-noisy",
        "ibm-runtime",
        "torch-lif",
        "nengo-cpu",
        "loihi-emu",
        "loihi",
    } <= set(data["profiles"])
    assert all(str(site) in s for s in data["sources"])
    assert data["paper"] == "paper"
