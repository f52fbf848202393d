"""The README's "Python API" code blocks run as they are, in a fresh folder."""

from __future__ import annotations

import os
import re
import subprocess
import sys

from tests.conftest import ROOT


def readme_blocks() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text[text.index("## Python API") :]
    section = section[: section.index("\n## ", 1)]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


def test_the_readme_has_the_three_blocks():
    blocks = readme_blocks()
    assert len(blocks) == 3
    assert (
        "train(cfg, replace=True)" in blocks[0]
        and "evaluate_run" in blocks[0]
        and "trace.npz" in blocks[0]
    )
    assert "PettingZooWrapper" in blocks[1]
    assert "HybridPolicy.from_bundle" in blocks[2]


def _run(code: str, cwd) -> str:
    # A subprocess, as a user runs it: a fresh interpreter in the folder.
    proc = subprocess.run(
        [sys.executable, "-c", code],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "PYTHONWARNINGS": "ignore"},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def test_readme_quick_start_and_policy_blocks_run_and_rerun(tmp_path):
    blocks = readme_blocks()
    # The quick start, then the policy block, in one interpreter as a notebook runs them: in
    # an empty folder, then rerun there, as a user reruns them.
    for _ in range(2):
        out = _run(blocks[0] + "\n" + blocks[2], tmp_path)
        assert "nengo-cpu: return" in out
        assert (tmp_path / "runs" / "python-api" / "evaluations").is_dir()
        assert "steps x agents: (20, 2)" in out
        assert "policy: return" in out
    assert (tmp_path / "bundles" / "python-api" / "manifest.json").is_file()


def test_readme_torchrl_block_runs(tmp_path):
    assert "torch.Size([10, 4" in _run(readme_blocks()[1], tmp_path)
