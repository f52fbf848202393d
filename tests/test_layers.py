"""The layer rule (DESIGN.md "Layers and layout") holds, and the contract that says so bites.

``lint-imports`` (import-linter) reads the contracts in pyproject.toml and the real import graph
of ``qnm_hw``; the negative cases run it on a copy of the package with one forbidden import added.
"""

import shutil
import subprocess
import sys

import pytest

from tests.conftest import ROOT

# `python -c` puts the working directory first on sys.path, so the package found (and linted)
# is the one under `cwd`, not the installed one.
LINT = [
    sys.executable,
    "-c",
    "from importlinter.cli import lint_imports_command; lint_imports_command(['--no-cache'])",
]


def lint(root):
    return subprocess.run(LINT, cwd=root, capture_output=True, text=True, timeout=120)


def test_the_layer_contracts_hold():
    out = lint(ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "0 broken" in out.stdout and " kept" in out.stdout


@pytest.mark.parametrize(
    "module, line, broken",
    [
        # the quantum hardware reaching the forest
        ("hardware/quantum/backend.py", "import qnm_hw.env", "qnm_hw.hardware.quantum.backend ->"),
        # a lower layer importing a higher one
        ("algorithms/base.py", "import qnm_hw.runs.driver", "qnm_hw.algorithms.base ->"),
        # the shipped testing kit imported by the package
        ("runs/driver.py", "import qnm_hw.testing.faults", "qnm_hw.runs.driver ->"),
    ],
)
def test_a_forbidden_import_breaks_the_contract(tmp_path, module, line, broken):
    shutil.copytree(
        ROOT / "qnm_hw", tmp_path / "qnm_hw", ignore=shutil.ignore_patterns("__pycache__")
    )
    shutil.copy(ROOT / "pyproject.toml", tmp_path)
    with open(tmp_path / "qnm_hw" / module, "a") as f:
        f.write(f"\n{line}  # forbidden\n")
    out = lint(tmp_path)
    assert out.returncode != 0
    assert broken in out.stdout, out.stdout
