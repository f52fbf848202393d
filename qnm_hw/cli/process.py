"""The command line's process policy: signals, interrupts, the user's environment, exit codes.

Exit codes: 0 success, 2 bad input (one line on stderr, no traceback), 3 a port check that
ran and failed its thresholds, 1 internal error (set ``QNM_HW_DEBUG=1`` for the traceback);
after a signal, 128 + its number. :func:`run` runs the typer app under this policy; a long
command says what to do after an interrupt with :func:`on_interrupt`.
"""

from __future__ import annotations

import errno
import os
import signal
import sys
import threading
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import typer

from qnm_hw.core.errors import UserError
from qnm_hw.core.secrets import redact

# -- interrupts and the user's environment ----------------------------------------------------
#: Exit code of a run stopped by each signal: 128 + the signal number, the shell's convention
#: (what a shell reports for a process the signal killed), so a supervisor that sent SIGTERM
#: sees 143 and a Ctrl-C 130, whichever way the process ended.
_SIGNALS: dict[int, str] = {
    signal.SIGINT: "SIGINT",
    signal.SIGTERM: "SIGTERM",
    signal.SIGHUP: "SIGHUP",
}
_received: list[int] = []


def _nothing_half_written() -> str:
    return "nothing was left half-written; run the command again"


#: What the interrupted command tells the user to do next (set by the long commands).
_interrupt_hint: Callable[[], str] = _nothing_half_written


def on_interrupt(hint: Callable[[], str]) -> None:
    """What an interrupt of the running command tells the user to do next (``hint()``)."""
    global _interrupt_hint
    _interrupt_hint = hint


def resume_hint(run_dir: str | Path) -> Callable[[], str]:
    """The interrupt hint of a training run in ``run_dir``: resume it, once it has started."""

    def hint() -> str:
        if (Path(run_dir) / "config.toml").is_file():
            return f"resume with qnm-hw resume --run {run_dir}"
        return "no run was started; run the command again"

    return hint


def _raise_interrupt(signum: int, frame: Any) -> None:  # noqa: ARG001
    # SIGTERM and SIGHUP end the command the way Ctrl-C does: the stack unwinds through every
    # ``finally`` (locks released, temp files removed), so the last checkpoint stays valid.
    _received.append(signum)
    raise KeyboardInterrupt


def _install_signal_handlers() -> None:
    if threading.current_thread() is not threading.main_thread():
        return  # signals are delivered to the main thread only (e.g. main() called in a test)
    for signum in _SIGNALS:
        signal.signal(signum, _raise_interrupt)


def _exit_interrupted() -> None:
    signum = _received[0] if _received else signal.SIGINT
    # Further signals while the message is printed must not print a traceback instead.
    for s in _SIGNALS:
        signal.signal(s, signal.SIG_IGN)
    print(f"qnm-hw: interrupted ({_SIGNALS[signum]}); {_interrupt_hint()}", file=sys.stderr)
    sys.exit(128 + signum)


#: OS errors that are the user's environment, with what to do about each.
_ENVIRONMENT_ERRNOS = {
    errno.ENOSPC: "free space there or choose another folder",
    errno.EDQUOT: "the disk quota is used up: free space or choose another folder",
    errno.EROFS: "that file system is read-only: choose a writable folder",
    errno.EACCES: "permission denied: choose a folder you can write or fix its permissions",
    errno.EPERM: "operation not permitted there: choose another folder",
    errno.ENAMETOOLONG: "shorten the path",
    errno.ENOTDIR: "a part of that path is a file, not a folder: choose another path",
    errno.EISDIR: "that path is a folder: give a file",
    errno.EEXIST: "that path exists (perhaps as a file): choose another path",
    errno.ELOOP: "too many symbolic links in that path",
    errno.ENOENT: "a folder on that path does not exist (or was removed): check the path",
    errno.EMFILE: "too many open files: raise the limit (ulimit -n)",
    errno.ENFILE: "too many open files on this system",
    errno.EIO: "the device reported an I/O error",
    errno.ETXTBSY: "that file is busy",
}


def _environment_error(err: BaseException | None) -> OSError | None:
    """The OSError of the user's environment behind ``err`` (itself or its cause), if any."""
    while err is not None:
        if isinstance(err, OSError) and err.errno in _ENVIRONMENT_ERRNOS:
            return err
        err = err.__cause__
    return None


def _exit_environment_error(err: OSError) -> None:
    where = err.filename if err.filename is not None else "(path not known)"
    if err.filename2 is not None:
        where = f"{where} -> {err.filename2}"
    code = cast(int, err.errno)  # _environment_error picked the error by its errno
    name = errno.errorcode.get(code, str(code))
    hint = _ENVIRONMENT_ERRNOS[code]
    print(
        f"qnm-hw: error: {os.strerror(code)} ({name}): {redact(str(where))}; {hint} "
        "(files written before are intact)",
        file=sys.stderr,
    )
    sys.exit(2)


def run(app: typer.Typer, argv: list[str] | None = None) -> None:
    """Run ``app`` on ``argv`` as the console script: errors to exit codes and one-line messages."""
    _install_signal_handlers()
    try:
        # standalone_mode=False: typer returns a command's exit code (130 after Ctrl-C)
        # instead of exiting, and raises the errors mapped below.
        code = app(args=argv, prog_name="qnm-hw", standalone_mode=False)
    except UserError as err:
        print(f"qnm-hw: error: {redact(str(err))}", file=sys.stderr)
        sys.exit(err.exit_code)
    except typer.Exit as err:
        sys.exit(err.exit_code)
    except typer.TyperException as err:
        # Bare `qnm-hw`: the "error" is the help text. Typer vendors click privately, so its
        # NoArgsIsHelpError is known by name only (typer's own rich_utils checks it this way).
        if err.__class__.__name__ == "NoArgsIsHelpError" or not err.format_message():
            print(err.format_message())
            sys.exit(0)
        # Usage errors (unknown flag, bad value): the parser's own message, exit 2.
        print(f"qnm-hw: error: {redact(err.format_message())}", file=sys.stderr)
        sys.exit(err.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        _exit_interrupted()
    except Exception as err:
        env_err = _environment_error(err)
        if env_err is not None:
            _exit_environment_error(env_err)
        # A bug: say so, keep the traceback behind a switch.
        if os.environ.get("QNM_HW_DEBUG"):
            print(redact(traceback.format_exc()), file=sys.stderr)
        print(
            f"qnm-hw: internal error: {err.__class__.__name__}: {redact(str(err))} "
            "(set QNM_HW_DEBUG=1 for the traceback; please report it)",
            file=sys.stderr,
        )
        sys.exit(1)
    if _received or code == 130:
        _exit_interrupted()
    sys.exit(code if isinstance(code, int) else 0)
