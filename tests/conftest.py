"""Shared fixtures: the real console script, and deterministic thread settings."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

# Torch and BLAS threads compete on small machines; tests use one of each deliberately.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
QNM_HW = Path(sys.executable).with_name("qnm-hw")


@dataclass
class CliResult:
    """What a run of the real ``qnm-hw`` console script produced."""

    code: int
    stdout: str
    stderr: str


def run_cli(
    *args: str, env: dict[str, str] | None = None, cwd: Path | None = None, timeout: float = 600
) -> CliResult:
    """Run the installed ``qnm-hw`` console script in a subprocess."""
    full_env = {**os.environ, **(env or {})}
    proc = subprocess.run(
        [str(QNM_HW), *args],
        capture_output=True,
        text=True,
        env=full_env,
        cwd=cwd or ROOT,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )
    return CliResult(proc.returncode, proc.stdout, proc.stderr)


@pytest.fixture
def cli():
    """The real console script as a callable: ``cli("backends", "--json")``."""
    return run_cli


def assert_clean_user_error(result: CliResult, *needles: str) -> None:
    """Exit code 2, one line on stderr naming the problem, and no traceback."""
    assert result.code == 2, (result.code, result.stdout, result.stderr)
    assert "Traceback" not in result.stderr + result.stdout
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, result.stderr
    for needle in needles:
        assert needle.lower() in lines[0].lower(), (needle, lines[0])


def start_cli(*args: str, cwd: Path | None = None, log: Path | None = None) -> subprocess.Popen:
    """Start the real console script in the background (for kill tests).

    Args:
        args: The command line.
        cwd: Working directory (default: the repository root).
        log: File that receives stdout and stderr together (default: discarded).
    """
    out = open(log, "w") if log is not None else subprocess.DEVNULL  # noqa: SIM115
    try:
        return subprocess.Popen(
            [str(QNM_HW), *args],
            cwd=cwd or ROOT,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT if log is not None else subprocess.DEVNULL,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    finally:
        if log is not None:
            out.close()


def kill_when(
    proc: subprocess.Popen, state: Callable[[], bool], what: str, sig: int = signal.SIGKILL
) -> bool:
    """Send ``sig`` (SIGKILL) to ``proc`` as soon as ``state()`` holds; False if it exited before.

    Kill tests wait for a state of the files (never a number of seconds), so they kill at the
    same point of the run however loaded the machine is. The deadline only bounds a hang.
    """
    deadline = time.monotonic() + 900
    while not state():
        if proc.poll() is not None:
            return False
        assert time.monotonic() < deadline, f"never reached: {what}"
        time.sleep(0.01)
    proc.send_signal(sig)
    proc.wait(300)
    return True


def pytest_sessionfinish(session, exitstatus):  # noqa: ARG001
    """Under xdist, a worker hands its count of hostile inputs to the controller."""
    from tests.fuzz_mutations import FUZZ_CASES

    workeroutput = getattr(session.config, "workeroutput", None)
    if workeroutput is not None:
        workeroutput["fuzz_cases"] = dict(FUZZ_CASES)


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):  # noqa: ARG001
    """The controller adds up the workers' counts (``make test`` runs ``-n auto``)."""
    from tests.fuzz_mutations import FUZZ_CASES

    FUZZ_CASES.update(getattr(node, "workeroutput", {}).get("fuzz_cases", {}))


def pytest_terminal_summary(terminalreporter, exitstatus, config):  # noqa: ARG001
    """Report how many fuzzed inputs each kind of hostile-input test tried."""
    from tests.fuzz_mutations import FUZZ_CASES

    if FUZZ_CASES:
        total = sum(FUZZ_CASES.values())
        parts = ", ".join(f"{k} {v}" for k, v in sorted(FUZZ_CASES.items()))
        terminalreporter.write_line(f"hostile/malformed inputs tried: {total} ({parts})")
