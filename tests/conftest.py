"""Shared fixtures: the real console script, and deterministic thread settings."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.cli_server import Background, CliServer, forkable

# Torch and BLAS threads compete on small machines; tests use one of each deliberately.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
QNM_HW = Path(sys.executable).with_name("qnm-hw")
# One server per test process: pytest imports this file as ``conftest`` and the tests import it
# as ``tests.conftest``, two modules, which would start two servers (8 s of CPU each).
_SERVER = CliServer.shared(ROOT)


@dataclass
class CliResult:
    """What a run of the real ``qnm-hw`` console script produced."""

    code: int
    stdout: str
    stderr: str


def run_cli(
    *args: str, env: dict[str, str] | None = None, cwd: Path | None = None, timeout: float = 600
) -> CliResult:
    """Run the installed ``qnm-hw`` console script in its own process.

    Forked from the worker's CLI server where the environment allows (the same command, its
    imports already paid: :mod:`tests.cli_server`), else a fresh subprocess.
    """
    full_env = {**os.environ, **(env or {})}
    if forkable(env or {}):
        with tempfile.TemporaryDirectory(prefix="qnm-cli-") as tmp:
            out, err = Path(tmp) / "out", Path(tmp) / "err"
            code = _SERVER.run(list(args), full_env, cwd or ROOT, out, err, timeout)
            read = lambda p: p.read_text(errors="replace") if p.exists() else ""  # noqa: E731
            return CliResult(code, read(out), read(err))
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


@pytest.fixture(scope="session", autouse=True)
def _session_user_data(tmp_path_factory):
    """An empty user data folder (``$XDG_DATA_HOME``) for session and module fixtures.

    Runs use the user's own calibration record of a profile before the shipped one
    (qnm_hw.hardware.records.choose_record), so a record the machine's user wrote with
    `qnm-hw calibrate` must not change what the tests measure.
    """
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XDG_DATA_HOME", str(tmp_path_factory.mktemp("xdg-session")))
        yield


@pytest.fixture(autouse=True)
def user_data(tmp_path_factory, monkeypatch):
    """Each test's own empty user data folder (the CLI's subprocesses inherit it).

    A test's `qnm-hw calibrate` without --out writes there, so no other test sees its record.
    """
    folder = tmp_path_factory.mktemp("xdg")
    monkeypatch.setenv("XDG_DATA_HOME", str(folder))
    return folder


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


def start_cli(
    *args: str, cwd: Path | None = None, log: Path | None = None
) -> subprocess.Popen | Background:
    """Start the real console script in the background (for kill tests), unbuffered.

    Forked from the worker's CLI server where the environment allows (a
    :class:`~tests.cli_server.Background` with Popen's ``pid``, ``poll``, ``wait``,
    ``send_signal``, ``kill`` and ``returncode``), else a fresh subprocess.

    Args:
        args: The command line.
        cwd: Working directory (default: the repository root).
        log: File that receives stdout and stderr together (default: discarded).
    """
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}  # also for the processes the command starts
    if forkable({}):  # the child itself is made unbuffered (its stdio reconfigured)
        where = str(log) if log is not None else os.devnull
        return _SERVER.start(list(args), env, cwd or ROOT, Path(where), True)
    out = open(log, "w") if log is not None else subprocess.DEVNULL  # noqa: SIM115
    try:
        return subprocess.Popen(
            [str(QNM_HW), *args],
            cwd=cwd or ROOT,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT if log is not None else subprocess.DEVNULL,
            env=env,
        )
    finally:
        if log is not None:
            out.close()


def kill_when(
    proc: subprocess.Popen | Background,
    state: Callable[[], bool],
    what: str,
    sig: int = signal.SIGKILL,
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


#: Counts handed back by pytest-xdist workers (the controller runs no test itself).
_FROM_WORKERS: dict[str, Counter] = {"fuzz": Counter(), "matrix": Counter()}


def _tallies() -> dict[str, dict[str, int]]:
    """This process's counts: hostile inputs tried per kind, matrix cells run and skipped."""
    from tests.cli.matrix import TALLY
    from tests.fuzz_mutations import FUZZ_CASES

    return {"fuzz": dict(FUZZ_CASES), "matrix": dict(TALLY)}


def pytest_sessionfinish(session, exitstatus):  # noqa: ARG001
    """On an xdist worker, hand this worker's counts to the controller."""
    if hasattr(session.config, "workeroutput"):
        session.config.workeroutput["tallies"] = json.dumps(_tallies())


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):  # noqa: ARG001
    """On the xdist controller, add up what each worker counted."""
    for key, counts in json.loads(getattr(node, "workeroutput", {}).get("tallies", "{}")).items():
        _FROM_WORKERS[key].update(counts)


def pytest_terminal_summary(terminalreporter, exitstatus, config):  # noqa: ARG001
    """Report how many fuzzed inputs each kind of hostile-input test tried, and matrix cells."""
    from tests.cli.matrix import cells

    local = _tallies()
    fuzz = Counter(local["fuzz"]) + _FROM_WORKERS["fuzz"]
    if fuzz:
        total = sum(fuzz.values())
        parts = ", ".join(f"{k} {v}" for k, v in sorted(fuzz.items()))
        terminalreporter.write_line(f"hostile/malformed inputs tried: {total} ({parts})")
    matrix = Counter(local["matrix"]) + _FROM_WORKERS["matrix"]
    if matrix:
        terminalreporter.write_line(
            f"command-by-backend matrix: {matrix['run']} cells run, {matrix['skipped']} skipped "
            f"(cannot run here), of {len(cells())} (the rest: make test-slow)"
        )
