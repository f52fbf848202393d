"""Progress of long commands: a rich bar on a terminal, plain lines everywhere else.

Every long command (``run``, ``train``, ``resume``, ``port``, ``calibrate``, ``compare``) goes
through phases (training, evaluation, reporting...), each a known number of steps. On a
terminal a phase is a rich bar with its label, the step count, live statistics, the elapsed
time and a labelled ETA. Under a pipe, ``nohup`` or a batch scheduler a live bar is invisible
until the end (rich redraws one line in place, and a log file keeps only the last frame), so
there each step is one flushed line on stderr instead::

    training: episode 3/12  return 4.21  coverage 0.310  (elapsed 9s, ETA 27s)

rich decides what a terminal is (``Console.is_terminal``): ``TTY_COMPATIBLE=0`` forces the
plain lines, ``TTY_COMPATIBLE=1`` the bar. The rest of qnm-hw reports progress through plain
callbacks; only the command line turns them into one of these.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


class Phase:
    """One phase of a command: ``update(done, stats)`` after each of its ``total`` steps."""

    def __init__(self, reporter: Reporter, label: str, total: int, unit: str, done: int) -> None:
        self.label, self.total, self.unit = label, total, unit
        self._reporter = reporter
        self._first = done  # steps done before this process started (a resumed run)
        self._t0 = time.monotonic()
        self._task = None
        if reporter.bar is not None:
            self._task = reporter.bar.add_task(label, total=total, completed=done, stats="")

    def eta_s(self, done: int) -> float | None:
        """Seconds left at this phase's pace so far (None before its first step)."""
        ran = done - self._first
        if ran <= 0:
            return None
        return (time.monotonic() - self._t0) / ran * (self.total - done)

    def update(self, done: int, stats: str = "") -> None:
        """Record that ``done`` of ``total`` steps are finished."""
        bar = self._reporter.bar
        if bar is not None:
            bar.update(self._task, completed=done, stats=stats)
            return
        eta = self.eta_s(done)
        timing = f"elapsed {_clock(time.monotonic() - self._t0)}"
        timing += f", ETA {_clock(eta)}" if eta is not None else ""
        text = f"{self.label}: {self.unit} {done}/{self.total}"
        self._reporter.line(f"{text}  {stats}  ({timing})" if stats else f"{text}  ({timing})")


class Reporter:
    """Where a command's progress goes: a live rich bar, or plain lines (see the module doc)."""

    def __init__(self, console: Console | None = None) -> None:
        self.console = console if console is not None else Console(stderr=True, highlight=False)
        self.live = self.console.is_terminal and not self.console.is_dumb_terminal
        self.bar: Progress | None = None

    def line(self, text: str) -> None:
        """One plain line, flushed at once (a log file shows it while the command runs)."""
        if self.bar is not None:
            self.bar.console.print(text, markup=False, highlight=False)
            return
        self.console.file.write(text + "\n")
        self.console.file.flush()

    @contextmanager
    def phase(self, label: str, total: int, unit: str, done: int = 0) -> Iterator[Phase]:
        """A labelled phase of ``total`` steps of ``unit``, ``done`` of them already finished."""
        if self.live:
            self.bar = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                TextColumn(unit),
                MofNCompleteColumn(),
                TextColumn("{task.fields[stats]}"),
                TextColumn("elapsed"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                console=self.console,
                transient=False,
            )
            self.bar.start()
        else:
            self.line(f"{label}: {total - done} {unit}(s) to go")
        try:
            yield Phase(self, label, total, unit, done)
        finally:
            if self.bar is not None:
                self.bar.stop()
                self.bar = None


class PhasedProgress:
    """A ``(phase, done, total, metrics)`` callback that draws each phase in turn.

    The library's long loops report through such callbacks (:data:`qnm_hw.runs.ProgressFn`);
    they call it once when a phase starts (with the steps already done) and after each step.
    This one opens a :class:`Phase` when a new phase name appears and closes the previous
    one. Call :meth:`close` at the end.

    Args:
        reporter: Where the phases are drawn.
        units: What one step of each phase is (``{"training": "episode"}``); default: the
            phase name's last word in the singular (``target episodes`` -> ``episode``), or
            ``step``.
        stats: Turns a step's metrics into the text shown beside the count.
    """

    def __init__(
        self,
        reporter: Reporter,
        units: dict[str, str],
        stats: Callable[[dict[str, Any]], str] = lambda m: "",
    ) -> None:
        self.reporter, self.units, self.stats = reporter, units, stats
        self._open: tuple[str, AbstractContextManager[Phase], Phase] | None = None

    def __call__(self, name: str, done: int, total: int, metrics: dict[str, Any]) -> None:
        """Record step ``done`` of ``total`` of phase ``name``."""
        if self._open is None or self._open[0] != name:
            # The first call of a phase comes before its first step (``done`` steps were
            # finished earlier, e.g. before a resume): it opens the phase and starts its clock.
            self.close()
            unit = self.units.get(name, name.split()[-1].rstrip("s") if " " in name else "step")
            cm = self.reporter.phase(name, total, unit, done=done)
            self._open = (name, cm, cm.__enter__())
            return
        self._open[2].update(done, self.stats(metrics))

    def close(self) -> None:
        """Close the open phase, if any."""
        if self._open is not None:
            _, cm, _ = self._open
            self._open = None
            cm.__exit__(None, None, None)
