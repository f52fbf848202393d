"""Calling a hardware backend that may fail or hang: retry with backoff, then give up cleanly.

The caller decides what giving up means; the hybrid agent fails over to the prior, so the
episode goes on and the event is counted.
"""

from __future__ import annotations

import concurrent.futures as cf
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

from qnm_hw.core.secrets import redact

T = TypeVar("T")


@dataclass
class CallOutcome(Generic[T]):
    """What :func:`call_with_retry` got.

    Attributes:
        value: The result, or None when every attempt failed.
        attempts: How many attempts were made.
        error: One line describing the last failure ("" on success).
        timed_out: Whether the last failure was a timeout.
    """

    value: T | None
    attempts: int
    error: str = ""
    timed_out: bool = False

    @property
    def ok(self) -> bool:
        """Whether a value was obtained."""
        return self.error == ""


class BackendCaller:
    """Runs backend calls in a worker thread so a hung call can be abandoned at a timeout."""

    def __init__(self) -> None:
        self._pool = cf.ThreadPoolExecutor(max_workers=1, thread_name_prefix="qnm-hw-backend")

    def call(
        self,
        fn: Callable[[], T],
        *,
        retries: int,
        timeout_s: float,
        backoff_s: float = 0.05,
        validate: Callable[[T], None] | None = None,
    ) -> CallOutcome[T]:
        """Call ``fn`` up to ``retries + 1`` times; ``validate`` raises on a malformed result."""
        error, timed_out = "", False
        for attempt in range(1, retries + 2):
            future = self._pool.submit(fn)
            try:
                value = future.result(timeout=timeout_s)
                if validate is not None:
                    validate(value)
                return CallOutcome(value, attempt)
            except cf.TimeoutError:
                error, timed_out = f"no answer within {timeout_s:g} s", True
                # A hung worker cannot be killed; start a fresh pool so the next try is not
                # queued behind it.
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = cf.ThreadPoolExecutor(max_workers=1)
            except Exception as err:  # any backend failure is retried, then failed over
                error, timed_out = redact(f"{err.__class__.__name__}: {err}"), False
            if attempt <= retries:
                time.sleep(backoff_s * 2 ** (attempt - 1))
        return CallOutcome(None, retries + 1, " ".join(error.split()), timed_out)

    def close(self) -> None:
        """Stop the worker thread (a hung call is abandoned)."""
        self._pool.shutdown(wait=False, cancel_futures=True)
