"""Calling a hardware backend that may fail or hang: retry with backoff, then give up cleanly.

The caller decides what giving up means; the hybrid agent fails over to the prior, so the
episode goes on and the event is counted. A backend object whose call hung is never called again
(see :class:`BackendCaller`).
"""

from __future__ import annotations

import concurrent.futures as cf
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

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


class Closeable(Protocol):
    """A backend object a :class:`BackendCaller` owns: a quantum backend or a spiking runner."""

    def close(self) -> None:
        """Release what it holds."""
        ...


R = TypeVar("R", bound=Closeable)


class BackendCaller(Generic[R]):
    """Calls into one backend object in a worker thread, so a hung call can be abandoned.

    A thread cannot be killed, and an abandoned call may still be running inside the object
    (a quantum backend's compile cache and RNG, a runner's simulator state). So after a timeout
    that object is never used again: the caller makes a fresh one (``make(old)``) for the next
    try and closes the old one when its call finally returns.

    Attributes:
        resource: The object calls go to now.
        replaced: How many times a hung object was abandoned for a fresh one.
    """

    def __init__(
        self, make: Callable[[R | None], R], *, on_fresh: Callable[[R], None] | None = None
    ) -> None:
        """Make the first object.

        Args:
            make: Builds an object; gets the abandoned one (None the first time), e.g. to
                build a fresh runner for the same network.
            on_fresh: Called with each replacement (not the first object), e.g. to rebuild
                what was derived from the old one.
        """
        self._make, self._on_fresh = make, on_fresh
        self.resource: R = make(None)
        self.replaced = 0
        self._pool = self._new_pool()

    @staticmethod
    def _new_pool() -> cf.ThreadPoolExecutor:
        return cf.ThreadPoolExecutor(max_workers=1, thread_name_prefix="qnm-hw-backend")

    def call(
        self,
        fn: Callable[[R], T],
        *,
        retries: int,
        timeout_s: float,
        backoff_s: float = 0.05,
        validate: Callable[[T], None] | None = None,
    ) -> CallOutcome[T]:
        """Call ``fn(resource)`` up to ``retries + 1`` times; ``validate`` raises on bad results."""
        error, timed_out = "", False
        for attempt in range(1, retries + 2):
            resource = self.resource
            future = self._pool.submit(fn, resource)
            try:
                value = future.result(timeout=timeout_s)
                if validate is not None:
                    validate(value)
                return CallOutcome(value, attempt)
            except cf.TimeoutError:
                error, timed_out = f"no answer within {timeout_s:g} s", True
                self._abandon(future, resource)
            except Exception as err:  # any backend failure is retried, then failed over
                error, timed_out = redact(f"{err.__class__.__name__}: {err}"), False
            if attempt <= retries:
                time.sleep(backoff_s * 2 ** (attempt - 1))
        return CallOutcome(None, retries + 1, " ".join(error.split()), timed_out)

    def _abandon(self, future: cf.Future, resource: R) -> None:
        """Leave the hung call its own thread and object; the next try gets fresh ones."""
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = self._new_pool()
        future.add_done_callback(lambda _f: resource.close())
        self.resource = self._make(resource)
        self.replaced += 1
        if self._on_fresh is not None:
            self._on_fresh(self.resource)

    def replace(self, resource: R) -> None:
        """Use ``resource`` from now on (the current one is closed)."""
        self.resource.close()
        self.resource = resource

    def close(self) -> None:
        """Stop the worker thread (a hung call is abandoned) and close the object."""
        self._pool.shutdown(wait=False, cancel_futures=True)
        self.resource.close()
