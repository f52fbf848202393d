"""Imports sit at the top of qnm_hw's modules: a function-level import must say why.

Lazy imports hide the real dependency graph (the layer contract of tests/test_layers.py reads
it); the exceptions are optional or heavy dependencies, each with a comment on its line or just
above it, and the CLI's per-command imports (explained in qnm_hw/cli/commands/__init__.py).
"""

import ast
from pathlib import Path

from tests.conftest import ROOT

#: The command modules import the layer each command drives when it runs.
EXEMPT_UNDER = "qnm_hw/cli/commands/"


def unexplained_lazy_imports(root: Path) -> list[str]:
    """``path:line module`` of every import inside a function without a comment saying why."""
    found = []
    for path in sorted(root.rglob("*.py")):
        rel = str(path.relative_to(root.parent))
        if rel.startswith(EXEMPT_UNDER):
            continue
        lines = path.read_text(encoding="utf-8").splitlines()
        tree = ast.parse("\n".join(lines))
        for fn in ast.walk(tree):
            if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            for node in ast.walk(fn):
                if isinstance(node, ast.Import | ast.ImportFrom):
                    own = lines[node.lineno - 1 : node.end_lineno]
                    # The comment may sit on the import or just above it (above a ``try:``).
                    above = lines[max(0, node.lineno - 3) : node.lineno - 1]
                    said = any("#" in s for s in own) or any(
                        s.strip().startswith("#") for s in above
                    )
                    if not said:
                        name = (
                            node.module if isinstance(node, ast.ImportFrom) else node.names[0].name
                        )
                        found.append(f"{rel}:{node.lineno} {name}")
    return found


def test_function_level_imports_say_why():
    lazy = unexplained_lazy_imports(ROOT / "qnm_hw")
    assert not lazy, "move to the top of the file, or comment why it is lazy: " + "; ".join(lazy)


def test_the_check_finds_an_unexplained_lazy_import(tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "m.py").write_text(
        "def f():\n    import json\n\n\ndef g():\n    import ray  # optional extra\n"
    )
    assert unexplained_lazy_imports(pkg) == ["pkg/m.py:2 json"]
