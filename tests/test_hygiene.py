"""The install, CI and type-checker settings say what the docs say they do.

The torch build is pinned where the Makefile installs (constraints.txt), not in the library's
requirements; CI runs lint, types, docs and tests; the type checker is strict on the seams and
its list of modules not yet checked holds only modules that exist and no seam.
"""

import tomllib
from pathlib import Path

from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
SEAMS = {
    "qnm_hw.algorithms.base",
    "qnm_hw.core.registry",
    "qnm_hw.hardware.quantum.backend",
    "qnm_hw.hardware.neuromorphic.backend",
    "qnm_hw.hybrid.policy",
}
STRICT_FLAGS = (
    "disallow_any_generics",
    "disallow_untyped_defs",
    "disallow_incomplete_defs",
    "disallow_untyped_calls",
    "check_untyped_defs",
    "warn_return_any",
    "warn_unused_ignores",
    "strict_equality",
)


def _requirement(name: str) -> Requirement:
    reqs = [Requirement(r) for r in PYPROJECT["project"]["dependencies"]]
    return next(r for r in reqs if r.name == name)


def test_the_library_asks_for_a_torch_range_and_the_install_pins_the_build():
    torch = _requirement("torch")
    assert not any(s.operator in ("==", "===") for s in torch.specifier), torch
    assert torch.specifier.contains("2.20.0")  # a range: a newer torch beside us is fine
    pins = [
        Requirement(line)
        for line in (ROOT / "constraints.txt").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    ]
    assert [str(p) for p in pins if p.name == "torch"] == ["torch==2.13.0"]
    assert torch.specifier.contains("2.13.0")  # the pin satisfies the library's range


def test_make_install_uses_the_constraints_and_reinstalls_when_they_change():
    makefile = (ROOT / "Makefile").read_text()
    recipe = makefile[makefile.index("$(STAMP):") :].split("\n\n")[0]
    assert recipe.splitlines()[0].split(":")[1].split() == ["pyproject.toml", "constraints.txt"]
    installs = [ln for ln in recipe.splitlines() if "pip install" in ln and "-e " in ln]
    assert len(installs) == 1 and "-c constraints.txt" in installs[0]
    assert "torch==" not in recipe  # the pin lives in constraints.txt only


def test_ci_runs_lint_types_docs_and_tests_in_that_order():
    steps = [
        ln.strip()
        for ln in (ROOT / ".ci" / "run").read_text().splitlines()
        if ln.startswith("make ")
    ]
    assert steps == ["make lint", "make types", "make docs", "make test"]
    makefile = (ROOT / "Makefile").read_text()
    assert "\ntypes: $(STAMP)\n\t$(BIN)/mypy " in makefile


def test_the_seams_are_strict_and_the_unchecked_list_names_only_real_non_seam_modules():
    overrides = PYPROJECT["tool"]["mypy"]["overrides"]
    strict = [o for o in overrides if set(o["module"]) == SEAMS]
    assert len(strict) == 1 and all(strict[0].get(flag) is True for flag in STRICT_FLAGS)
    unchecked = [m for o in overrides if o.get("ignore_errors") for m in o["module"]]
    assert not SEAMS & set(unchecked)
    for module in unchecked:
        path = ROOT / Path(*module.split("."))
        assert path.with_suffix(".py").is_file() or (path / "__init__.py").is_file(), module
    assert "mypy==2.5.0" in PYPROJECT["project"]["optional-dependencies"]["dev"]


def test_the_python_versions_stated_are_the_ones_pyproject_allows():
    assert PYPROJECT["project"]["requires-python"] == ">=3.11,<3.12"
    readme = (ROOT / "README.md").read_text()
    assert "Python 3.11 (the one version the stack runs on" in readme
    assert "## Python versions" in (ROOT / "docs" / "layout.md").read_text()


def test_one_version_number_in_pyproject_the_package_the_citation_and_the_changelog():
    import re

    import qnm_hw

    version = PYPROJECT["project"]["version"]
    assert qnm_hw.__version__ == version
    cff = (ROOT / "CITATION.cff").read_text()
    assert re.search(rf"^version: {re.escape(version)}$", cff, re.M), "CITATION.cff's version"
    # The changelog's newest release is this version, with its date; tags are v + the version.
    releases = re.findall(r"^## (\d+\.\d+\.\d+) - (\d{4}-\d{2}-\d{2})$", (
        ROOT / "CHANGELOG.md").read_text(), re.M)  # fmt: skip
    assert releases and releases[0][0] == version, releases[:2]
