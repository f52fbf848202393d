"""No function in qnm_hw is over 80 lines (def or first decorator to last line, docstring in).

A long function is split into named steps; this keeps it so.
"""

import ast
from pathlib import Path

from tests.conftest import ROOT

LIMIT = 80


def long_functions(root: Path, limit: int = LIMIT) -> list[str]:
    """``path:line name (n lines)`` of every function under ``root`` longer than ``limit``."""
    found = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                start = min([node.lineno] + [d.lineno for d in node.decorator_list])
                n = node.end_lineno - start + 1
                if n > limit:
                    found.append(f"{path.relative_to(root.parent)}:{node.lineno} {node.name} ({n})")
    return found


def test_no_function_in_the_package_is_over_80_lines():
    long = long_functions(ROOT / "qnm_hw")
    assert not long, "split into named steps: " + "; ".join(long)


def test_the_check_counts_a_function_that_is_one_line_too_long(tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    body = "\n".join(f"    x{i} = {i}" for i in range(LIMIT - 2))
    (pkg / "ok.py").write_text(f"def fits():\n    '''Doc.'''\n{body}\n")
    (pkg / "long.py").write_text(f"@staticmethod\ndef too_long():\n    '''Doc.'''\n{body}\n")
    assert long_functions(pkg) == [f"pkg/long.py:2 too_long ({LIMIT + 1})"]
