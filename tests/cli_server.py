"""A fork server for the CLI tests: the console script's imports paid once per test worker.

Every ``qnm-hw`` command a test runs is the real console script in its own process, with its
own arguments, environment, working directory, stdin, stdout, stderr and exit code. Started
from scratch, each one spends ~4 s of CPU importing torch, Qiskit and Nengo before it reads its
arguments, which was most of the fast suite's time. The server is one single-threaded process
that imports those once and then forks a child per command (:func:`serve`); the child sets the
command's environment and working directory, points fds 0/1/2 at /dev/null and the output
files, and runs :func:`qnm_hw.cli.app.main` as the console script does, then exits as the
interpreter would (atexit handlers, flushed streams). Nothing but imports happens in the server
before a fork (no thread is started; the imported objects are then moved out of the garbage
collector's sight, :func:`gc.freeze`: they live as long as a fresh process's imports, and a
child's collections skip them), so a child starts as a fresh process would, minus the
imports; the server is a fresh interpreter, so its signal dispositions are one's too.

What differs from a fresh process, and so goes to a real subprocess instead
(:func:`forkable`): an environment that changes how the interpreter or a library starts up
(``PYTHON*``, ``PATH``, ``LD_*``, thread counts, ``MPLCONFIGDIR``, ``MPLBACKEND``). Set
``QNM_HW_TEST_SUBPROCESS=1`` to run every command as a fresh subprocess.

Protocol (one JSON line each way, per command): the client sends ``{"args", "env", "cwd",
"out", "err"}``; the server answers ``{"pid": PID}`` when the child is forked and ``{"code":
CODE}`` when it has exited (``-N`` for a signal, as :mod:`subprocess` reports it). A command
sent with ``"background": true`` (the kill tests') gets only the ``{"pid"}`` answer; the
client then sends ``{"poll": PID}`` and the server answers ``{"code": CODE}``, null while it
runs (:class:`Background`).
"""

from __future__ import annotations

import atexit
import gc
import json
import os
import select
import signal
import subprocess
import sys
import time
import traceback
from pathlib import Path
from typing import Any, ClassVar

#: Environment variables read when the interpreter or a library starts up, not per command.
STARTUP_PREFIXES = ("PYTHON", "LD_", "OMP_", "MKL_", "OPENBLAS_")
STARTUP_KEYS = {"PATH", "MPLCONFIGDIR", "MPLBACKEND", "QNM_HW_TEST_SUBPROCESS"}
#: What the server imports before it forks (what the commands import, heaviest first).
PRELOAD = (
    "torch",
    "torch._dynamo",  # what torch.optim imports on the first optimiser (2.5 s)
    "qiskit_aer",
    "nengo",
    "qnm_hw.cli.app",
    "qnm_hw.runs.driver",
    "qnm_hw.hybrid.algorithm",
    "qnm_hw.hardware.neuromorphic.nengo_cpu",
    "qnm_hw.hardware.quantum.aer",
    "qnm_hw.evaluation.report",  # matplotlib (Agg), for every command that writes a figure
    "matplotlib.backends.backend_pdf",  # the PDF beside every PNG
    "qnm_hw.runs.directory",
    "qnm_hw.hardware.neuromorphic.loihi",  # nengo-loihi
    "qnm_hw.evaluation.bundle",  # export, port
    "qnm_hw.evaluation.compare",
    "mitiq",  # ZNE
    "tabulate",  # what torch._dynamo's exit handler imports in every command
)
#: Entry-point groups whose plugins the server loads (imports) too: the transpiler's stages,
#: which every first pass manager of a process imports whole (qiskit_ibm_runtime's translation
#: plugins among them: 0.9 s of CPU in each command that compiles a circuit).
PRELOAD_ENTRY_POINTS = ("qiskit.transpiler.",)


def forkable(env: dict[str, str]) -> bool:
    """Whether a command with these environment changes can run in a forked child."""
    if os.environ.get("QNM_HW_TEST_SUBPROCESS") or env.get("QNM_HW_TEST_SUBPROCESS"):
        return False
    return not any(k.startswith(STARTUP_PREFIXES) or k in STARTUP_KEYS for k in env)


# -- the server ---------------------------------------------------------------------------------
def _child(req: dict[str, Any]) -> None:
    """In the forked child: become the command, run it, exit with its code (never returns)."""
    code = 1
    try:
        os.environ.clear()
        os.environ.update(req["env"])
        os.chdir(req["cwd"])
        for fd, path, flags in (
            (0, os.devnull, os.O_RDONLY),
            (1, req["out"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC),
            (2, req["err"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC),
        ):
            if fd == 2 and path == req["out"]:  # one log for both, as stderr=STDOUT
                os.dup2(1, 2)
                continue
            new = os.open(path, flags, 0o600)
            os.dup2(new, fd)
            os.close(new)
        if req.get("unbuffered"):  # what PYTHONUNBUFFERED does to a fresh interpreter's stdio
            for stream in (sys.stdout, sys.stderr):
                stream.reconfigure(line_buffering=True, write_through=True)
        sys.argv = ["qnm-hw", *req["args"]]
        from qnm_hw.cli.app import main

        try:
            main()
            code = 0
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
            if not isinstance(e.code, int | None):
                print(e.code, file=sys.stderr)
        except BaseException:  # what an uncaught exception does to a fresh interpreter
            traceback.print_exc()
            code = 1
    finally:  # the interpreter's own exit: atexit handlers, then the streams flushed
        atexit._run_exitfuncs()
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: S110 - a closed stream: nothing more can be written
                pass
        os._exit(code)


def serve() -> None:
    """The server's loop: preload, then one forked child per request line on stdin."""
    import importlib
    import importlib.metadata
    import importlib.util

    for name in PRELOAD:
        if importlib.util.find_spec(name.partition(".")[0]) is not None:  # else as a fresh process
            importlib.import_module(name)
    plugins = importlib.metadata.entry_points()
    for group in sorted(g for g in plugins.groups if g.startswith(PRELOAD_ENTRY_POINTS)):
        for ep in plugins.select(group=group):
            ep.load()
    # The preloaded objects go to gc's permanent generation: a child's first full collection
    # would otherwise walk (and so copy-on-write) all ~430,000 of them, 0.3 s of CPU per
    # command (the gc module's advice for a process that forks without exec).
    gc.freeze()
    reply = sys.stdout
    print(json.dumps({"ready": True}), file=reply, flush=True)
    for line in sys.stdin:
        req = json.loads(line)
        if "poll" in req:  # a background command: its exit code, or null while it runs
            pid, status = os.waitpid(req["poll"], os.WNOHANG)
            code = os.waitstatus_to_exitcode(status) if pid else None
            print(json.dumps({"code": code}), file=reply, flush=True)
            continue
        pid = os.fork()
        if pid == 0:
            _child(req)
        print(json.dumps({"pid": pid}), file=reply, flush=True)
        if req.get("background"):
            continue
        _, status = os.waitpid(pid, 0)
        print(json.dumps({"code": os.waitstatus_to_exitcode(status)}), file=reply, flush=True)


# -- the client ---------------------------------------------------------------------------------
class CliServer:
    """A test worker's connection to its server (started on first use)."""

    _shared: ClassVar[dict[Path, CliServer]] = {}

    def __init__(self, root: Path) -> None:
        self.root = root
        self.proc: subprocess.Popen[str] | None = None

    @classmethod
    def shared(cls, root: Path) -> CliServer:
        """The process's one connection for ``root``, whichever module asks."""
        return cls._shared.setdefault(root, cls(root))

    def _start(self) -> subprocess.Popen[str]:
        if self.proc is None or self.proc.poll() is not None:
            self.proc = subprocess.Popen(
                [sys.executable, "-c", "from tests.cli_server import serve; serve()"],
                cwd=self.root,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
                env={**os.environ, "PYTHONPATH": str(self.root)},
            )
            assert json.loads(self._read(self.proc, 600)) == {"ready": True}
            atexit.register(self.close)
        return self.proc

    def close(self) -> None:
        """End the server (its stdin closed: the loop ends) and close the pipes."""
        if self.proc is not None:
            for pipe in (self.proc.stdin, self.proc.stdout):
                if pipe is not None:
                    pipe.close()
            self.proc.wait(60)
            self.proc = None

    @staticmethod
    def _read(proc: subprocess.Popen[str], timeout: float) -> str:
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], timeout)
        if not ready:
            raise TimeoutError
        line = proc.stdout.readline()
        if not line:
            raise RuntimeError("the CLI test server exited")
        return line

    def _ask(self, req: dict[str, Any], timeout: float = 600) -> dict[str, Any]:
        proc = self._start()
        assert proc.stdin is not None
        proc.stdin.write(json.dumps(req) + "\n")
        proc.stdin.flush()
        return json.loads(self._read(proc, timeout))

    def start(
        self, args: list[str], env: dict[str, str], cwd: Path, log: Path, unbuffered: bool
    ) -> Background:
        """Start one command in a forked child and return at once (stdout and stderr: ``log``)."""
        if log != Path(os.devnull):
            log.write_bytes(b"")  # there on return, as a log Popen opens for its child
        req = {"args": args, "env": env, "cwd": str(cwd), "out": str(log), "err": str(log)}
        pid = self._ask({**req, "background": True, "unbuffered": unbuffered})["pid"]
        return Background(self, pid, ["qnm-hw", *args])

    def run(
        self, args: list[str], env: dict[str, str], cwd: Path, out: Path, err: Path, timeout: float
    ) -> int:
        """Run one command in a forked child; its exit code (raises TimeoutExpired)."""
        req = {"args": args, "env": env, "cwd": str(cwd), "out": str(out), "err": str(err)}
        pid = self._ask(req)["pid"]
        proc = self._start()  # the server that forked it
        deadline = time.monotonic() + timeout
        try:
            return int(json.loads(self._read(proc, timeout))["code"])
        except TimeoutError:
            os.kill(pid, signal.SIGKILL)
            self._read(proc, max(60.0, deadline - time.monotonic()))
            raise subprocess.TimeoutExpired(["qnm-hw", *args], timeout) from None


class Background:
    """A background command forked by the server, with the part of ``subprocess.Popen`` the
    kill tests use: ``pid``, ``poll``, ``wait``, ``send_signal``, ``kill``, ``returncode``.

    The server is the command's parent, so it reaps it; ``poll`` asks it. While a foreground
    command runs, the server answers nothing else, as the test waits on that command anyway.
    """

    def __init__(self, server: CliServer, pid: int, args: list[str]) -> None:
        self.server, self.pid, self.args = server, pid, args
        self.returncode: int | None = None

    def poll(self) -> int | None:  # noqa: D102 - Popen's
        if self.returncode is None:
            self.returncode = self.server._ask({"poll": self.pid})["code"]
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:  # noqa: D102 - Popen's
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(self.args, timeout or 0)
            time.sleep(0.01)
        assert self.returncode is not None
        return self.returncode

    def send_signal(self, sig: int) -> None:  # noqa: D102 - Popen's
        if self.poll() is None:  # not yet reaped: the pid is still the command's
            os.kill(self.pid, sig)

    def kill(self) -> None:  # noqa: D102 - Popen's
        self.send_signal(signal.SIGKILL)
