"""How long a quantum backend's jobs take, and the call timeout that follows from it.

A caller's configured timeout (``[safety] timeout_s``) is a *floor*: a backend whose jobs are
measured to take longer (a large fake device in IBM's local mode, a loaded laptop, a big batch)
gets ``headroom`` times its expected job time, so a local job that is merely slow is never
abandoned as hung, while a job that hangs still is. The expected time is modelled as a cost per
experiment (one parameter set of one circuit: a PUB of ``[B, P]`` values is B experiments) times
the batch size; the cost is measured on the backend's own recent jobs (the slowest of them, so
the machine's load is in it).
"""

from __future__ import annotations

import math

#: How many times its expected duration a job may take before its call counts as hung.
TIMEOUT_HEADROOM = 10.0
#: The longest scaled timeout (the configuration's own bound on ``timeout_s``).
MAX_TIMEOUT_S = 3600.0


def scaled_timeout_s(
    floor_s: float,
    expected_s: float | None,
    *,
    headroom: float = TIMEOUT_HEADROOM,
    cap_s: float = MAX_TIMEOUT_S,
) -> float:
    """The timeout of a call expected to take ``expected_s`` seconds.

    ``headroom * expected_s``, never below ``floor_s`` (the configured timeout) and never above
    ``cap_s`` unless ``floor_s`` is; ``floor_s`` when nothing is expected yet (``None``) or the
    expectation is not a finite non-negative number.
    """
    if expected_s is None or not math.isfinite(expected_s) or expected_s < 0:
        return floor_s
    return max(floor_s, min(cap_s, headroom * expected_s))


class JobClock:
    """The wall time per experiment of a backend's last ``window`` jobs.

    Per-job overhead is folded into the per-experiment cost of the job it was measured on, so
    a job larger than the measured ones is over-estimated, never under-estimated, by it.
    Written by the thread that runs a job and read by the one that sets the next timeout: the
    state is one tuple, replaced whole.
    """

    def __init__(self, window: int = 20) -> None:  # noqa: D107
        if window < 1:
            raise ValueError("window must be at least 1")
        self.window = window
        self._jobs: tuple[tuple[int, float], ...] = ()  # (experiments, seconds) per job

    def record(self, experiments: int, seconds: float) -> None:
        """A finished job of ``experiments`` experiments took ``seconds`` of wall time."""
        job = (max(1, int(experiments)), max(0.0, float(seconds)))
        self._jobs = (*self._jobs, job)[-self.window :]

    @property
    def jobs(self) -> int:
        """How many jobs are in the window."""
        return len(self._jobs)

    def expected_s(self, experiments: int | None = None) -> float | None:
        """Expected wall seconds of a job of ``experiments`` (None: like the largest recent one).

        The slowest recent per-experiment time times the batch size; None before any job.
        """
        jobs = self._jobs
        if not jobs:
            return None
        n = max(e for e, _ in jobs) if experiments is None else max(1, int(experiments))
        return n * max(s / e for e, s in jobs)
