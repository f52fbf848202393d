"""The README's "Python API" code blocks run as they are, in a fresh folder."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

from tests.conftest import ROOT


def readme_blocks() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text[text.index("## Python API") :]
    section = section[: section.index("\n## ", 1)]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


def test_the_readme_has_the_two_blocks():
    blocks = readme_blocks()
    assert len(blocks) == 2
    assert (
        "train(cfg, replace=True)" in blocks[0]
        and "evaluate_run" in blocks[0]
        and "trace.npz" in blocks[0]
    )
    assert "PettingZooWrapper" in blocks[1]


@pytest.mark.parametrize("index", [0, 1])
def test_readme_python_block_runs(tmp_path, index):
    code = readme_blocks()[index]
    # A subprocess, as a user runs it: a fresh interpreter in an empty folder; the quick
    # start twice, as a user reruns it.
    for _ in range(2 if index == 0 else 1):
        proc = subprocess.run(
            [sys.executable, "-c", code],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=600,
            env={**os.environ, "PYTHONWARNINGS": "ignore"},
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
    if index == 0:
        assert "nengo-cpu: return" in proc.stdout
        assert (tmp_path / "runs" / "python-api" / "evaluations").is_dir()
        assert "steps x agents: (20, 2)" in proc.stdout
    else:
        assert "torch.Size([10, 4" in proc.stdout
