"""The layer rule (DESIGN.md "Layers and layout") holds, and the contract that says so bites.

``lint-imports`` (import-linter) reads the contracts in pyproject.toml and the real import graph
of ``qnm_hw``; the negative cases run it on a copy of the package with one forbidden import added.
"""

import json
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
        # the port reaching into the hybrid past its public API
        ("evaluation/port.py", "import qnm_hw.hybrid.policy", "qnm_hw.evaluation.port ->"),
        # a baseline depending on the hybrid
        ("algorithms/vdn_snn.py", "import qnm_hw.hybrid", "qnm_hw.algorithms.vdn_snn ->"),
        # the spiking network depending on the hybrid (also a layer breach)
        ("spiking/learner.py", "import qnm_hw.hybrid.plans", "qnm_hw.spiking.learner ->"),
        # the CLI past the hybrid's public API, to a module no list named (the wildcard)
        ("cli/commands/runs.py", "import qnm_hw.hybrid.config", "qnm_hw.cli.commands.runs ->"),
        ("evaluation/bundle.py", "import qnm_hw.hybrid.split", "qnm_hw.evaluation.bundle ->"),
        # the hybrid's settings, which the run config loads, pulling in the hardware
        ("hybrid/config.py", "import qnm_hw.hardware.quantum", "qnm_hw.hybrid.config ->"),
        # a renderer importing a command, and the process policy importing the app
        ("cli/render.py", "import qnm_hw.cli.commands.runs", "qnm_hw.cli.render ->"),
        ("cli/process.py", "import qnm_hw.cli.app", "qnm_hw.cli.process ->"),
        # the options and the renderers are independent of each other
        ("cli/options.py", "import qnm_hw.cli.render", "qnm_hw.cli.options ->"),
        # a renderer running something (the driver) instead of formatting what it is given
        ("cli/render.py", "import qnm_hw.runs.driver", "qnm_hw.cli.render ->"),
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


def import_cycles(package: str = "qnm_hw", root=ROOT) -> list[list[str]]:
    """Every set of modules of ``package`` that import each other in a circle (Tarjan's SCCs).

    Type-checking-only imports count too: a circle there is a circle in the design.
    """
    code = (
        "import grimp, json\n"
        f"g = grimp.build_graph({package!r}, include_external_packages=False, cache_dir=None)\n"
        "print(json.dumps({m: sorted(g.find_modules_directly_imported_by(m)) for m in g.modules}))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    graph = json.loads(out.stdout)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for module in sorted(graph):
        if module not in index:
            visit(module)
    return cycles


def test_no_module_of_the_package_imports_itself_in_a_circle():
    assert import_cycles() == []


def test_an_import_circle_is_found(tmp_path):
    shutil.copytree(
        ROOT / "qnm_hw", tmp_path / "qnm_hw", ignore=shutil.ignore_patterns("__pycache__")
    )
    # technique.py (the base every technique builds on) importing the stack: the old circle
    with open(tmp_path / "qnm_hw" / "hardware" / "mitigation" / "technique.py", "a") as f:
        f.write("\nimport qnm_hw.hardware.mitigation.stack  # a circle\n")
    cycles = import_cycles(root=tmp_path)
    assert any("qnm_hw.hardware.mitigation.technique" in c for c in cycles), cycles
