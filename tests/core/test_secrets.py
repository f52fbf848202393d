"""The IBM token never reaches an output, a log, a record, a checkpoint or a report."""

from pathlib import Path

import pytest

from tests.runs.conftest import write_tiny

MARKER = "QNMHWSECRETMARKER0123456789abcdef"


def _files_contain(root: Path, needle: bytes) -> list[Path]:
    return [p for p in root.rglob("*") if p.is_file() and needle in p.read_bytes()]


@pytest.fixture
def secret_env(tmp_path):
    home = tmp_path / "home"
    home.mkdir()
    return {"QISKIT_IBM_TOKEN": MARKER, "HOME": str(home)}


def test_token_never_leaks_from_any_command(cli, tmp_path, secret_env):
    cfg = write_tiny(tmp_path / "tiny.toml", episodes=1)
    out = tmp_path / "out"
    commands = [
        ("backends",),
        ("backends", "--json"),
        ("show-config", "--quantum", "ibm-runtime"),
        ("run", "--quantum", "ibm-runtime", "--episodes", "1", "--out", str(out / "ibm")),
        (
            "calibrate",
            "--quantum",
            "ibm-runtime",
            "--job",
            "readout",
            "--out",
            str(out / "cal.json"),
        ),
        ("train", "--config", str(cfg), "--out", str(out / "run")),
        ("evaluate", "--run", str(out / "run"), "--quantum", "ibm-runtime"),
        ("export", "--run", str(out / "run"), "--out", str(out / "bundle")),
        (
            "port",
            "--bundle",
            str(out / "bundle"),
            "--quantum",
            "ibm-runtime",
            "--neuro",
            "torch-lif",
            "--episodes",
            "1",
            "--out",
            str(out / "port"),
        ),
        ("report", "--run", str(out / "run")),
        ("run", "--quantum", "nope"),
    ]
    codes = []
    for args in commands:
        r = cli(*args, env=secret_env)
        codes.append(r.code)
        assert MARKER not in r.stdout and MARKER not in r.stderr, args
        assert "Traceback" not in r.stderr, (args, r.stderr)
    assert codes[0] == 0 and codes[5] == 0  # the commands that should work did
    assert 2 in codes  # and the failing ones failed as bad input, not as crashes
    assert 1 not in codes, codes
    leaked = _files_contain(tmp_path, MARKER.encode())
    assert leaked == [], leaked
