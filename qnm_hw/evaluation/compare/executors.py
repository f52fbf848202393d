"""Executors: run the tasks of a comparison one by one, in local processes, or on Ray.

One interface (:class:`Executor.map`), three implementations with the same output: every
task writes its own run directory (``DIR/runs/<algo>/seed-<k>/``), so where a task ran does not
change what is on disk.

* ``sequential``: in this process (the baseline of the speed-up benchmark, and ``--jobs 1``).
* ``local``: a :class:`concurrent.futures.ProcessPoolExecutor` with the *spawn* start method
  (no state forked from the parent: torch and BLAS start clean), default one worker per core,
  each with one thread per numerical library. A worker that dies breaks the pool; the executor
  then starts a new pool and resubmits the unfinished tasks, up to ``max_retries`` times.
  Workers die with the process that started them (Linux ``PR_SET_PDEATHSIG``): a compare
  killed with SIGKILL leaves no orphan still training (and holding a run lock) when it is
  started again.
* ``ray``: Ray core tasks (``num_cpus=1`` each). Connects to an existing cluster at
  ``address`` (``qnm-hw compare --ray-address HOST:PORT``, else ``RAY_ADDRESS`` when set; the
  cluster's nodes must see the same output folder, e.g. a shared filesystem, and have qnm-hw
  installed), else starts a local cluster with ``num_cpus`` = jobs (default: cores) and no
  dashboard. Ray retries a task whose worker process dies (``max_retries``); an exception
  raised by the task itself is not retried (it would fail again).

A retried run does not start over: :func:`~qnm_hw.evaluation.compare.tasks.run_task` resumes it
from its newest verified checkpoint (the dead worker's run lock died with it).
"""

from __future__ import annotations

import abc
import ctypes
import ctypes.util
import os
import signal
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from multiprocessing import active_children, get_context
from typing import Any, ClassVar

from qnm_hw.core.errors import BackendUnavailable, UserError

EXECUTORS = ("sequential", "local", "ray")

TaskFn = Callable[[Any], dict[str, Any]]
ResultFn = Callable[["Outcome"], None]


@dataclass
class Outcome:
    """What became of one task: its result, or the one-line error it ended with."""

    task: Any
    result: dict[str, Any] | None = None
    error: str | None = None
    attempts: int = 1


def error_line(err: BaseException) -> str:
    """An exception as the one line a comparison reports: ``Type: message``."""
    return f"{err.__class__.__name__}: {' '.join(str(err).split())}"


class Executor(abc.ABC):
    """Runs a function over tasks, in parallel where it can; results in task order."""

    name: ClassVar[str]

    def __init__(self, jobs: int | None = None, max_retries: int = 2) -> None:
        if jobs is not None and jobs < 1:
            raise UserError(f"--jobs must be >= 1, got {jobs}")
        self.jobs = jobs or os.cpu_count() or 1
        self.max_retries = max_retries

    @abc.abstractmethod
    def map(
        self, fn: TaskFn, tasks: Sequence[Any], on_result: ResultFn | None = None
    ) -> list[Outcome]:
        """Run ``fn(task)`` for every task; ``on_result`` is called as each one ends."""


class SequentialExecutor(Executor):
    """Every task in this process, one after the other."""

    name = "sequential"

    def map(
        self, fn: TaskFn, tasks: Sequence[Any], on_result: ResultFn | None = None
    ) -> list[Outcome]:
        """Run the tasks in order."""
        out = []
        for task in tasks:
            try:
                o = Outcome(task, result=fn(task))
            except Exception as err:  # one failed run must not lose the others
                o = Outcome(task, error=error_line(err))
            out.append(o)
            if on_result is not None:
                on_result(o)
        return out


_PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>


def _die_with_parent() -> None:
    """Ask the kernel to SIGKILL this process when its parent dies (Linux; elsewhere a no-op).

    A pool worker otherwise keeps training after its compare was killed, and the rerun finds
    that run locked by the orphan.
    """
    if not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)


def _init_worker() -> None:
    _die_with_parent()
    # One core per run: the pool parallelises across runs. The variables reach the OpenMP
    # runtimes this worker loads later; the run's make_algorithm limits those already loaded.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")


class LocalExecutor(Executor):
    """Tasks in parallel worker processes on this machine (spawn start method)."""

    name = "local"

    def map(
        self, fn: TaskFn, tasks: Sequence[Any], on_result: ResultFn | None = None
    ) -> list[Outcome]:
        """Run the tasks on ``jobs`` processes; a broken pool is rebuilt and retried."""
        outcomes: dict[int, Outcome] = {}
        attempts = dict.fromkeys(range(len(tasks)), 0)
        pending = list(range(len(tasks)))
        while pending:
            workers = min(self.jobs, len(pending))
            with ProcessPoolExecutor(
                max_workers=workers, mp_context=get_context("spawn"), initializer=_init_worker
            ) as pool:
                futures = {}
                for i in pending:
                    attempts[i] += 1
                    futures[pool.submit(fn, tasks[i])] = i
                broken: list[int] = []
                waiting = set(futures)
                try:
                    self._collect(waiting, futures, tasks, attempts, outcomes, broken, on_result)
                except BaseException:
                    # Interrupted (Ctrl-C, SIGTERM): leaving the ``with`` would wait for every
                    # queued run. Drop the queue and stop the workers; each run keeps its last
                    # verified checkpoint, and the same command resumes them.
                    pool.shutdown(wait=False, cancel_futures=True)
                    for child in active_children():
                        child.terminate()
                    raise
            pending = sorted(broken)
        return [outcomes[i] for i in range(len(tasks))]

    def _collect(
        self,
        waiting: set,
        futures: dict,
        tasks: Sequence[Any],
        attempts: dict[int, int],
        outcomes: dict[int, Outcome],
        broken: list[int],
        on_result: ResultFn | None,
    ) -> None:
        """Wait for the submitted runs; a broken pool's unfinished ones go to ``broken``."""
        while waiting:
            done, waiting = wait(waiting, return_when=FIRST_COMPLETED)
            for fut in done:
                i = futures[fut]
                try:
                    o = Outcome(tasks[i], result=fut.result(), attempts=attempts[i])
                except BrokenProcessPool as err:
                    if attempts[i] <= self.max_retries:
                        broken.append(i)
                        continue
                    o = Outcome(tasks[i], error=error_line(err), attempts=attempts[i])
                except Exception as err:
                    o = Outcome(tasks[i], error=error_line(err), attempts=attempts[i])
                outcomes[i] = o
                if on_result is not None:
                    on_result(o)


def _ray_call(fn: TaskFn, task: Any) -> dict[str, Any]:
    return fn(task)


class RayExecutor(Executor):
    """Tasks as Ray core tasks, on an existing cluster or a local one started here.

    Args:
        jobs: Parallel tasks of a local cluster (its ``num_cpus``).
        max_retries: Retries of a task whose worker died.
        address: An existing cluster (``HOST:PORT`` of ``ray start --head``); None: the
            ``RAY_ADDRESS`` environment variable, or a local cluster when that is unset too.
    """

    name = "ray"

    def __init__(
        self, jobs: int | None = None, max_retries: int = 2, address: str | None = None
    ) -> None:
        super().__init__(jobs, max_retries)
        self.address = address
        try:
            import ray  # noqa: F401
        except ImportError:
            raise BackendUnavailable(
                "--executor ray needs Ray: pip install 'qnm-hw[ray]' (or 'ray>=2.9'), "
                "or use --executor local"
            ) from None

    def _connect(self) -> bool:
        """Connect or start a cluster; True when this call started it (and must stop it)."""
        import ray  # optional [ray] extra

        if ray.is_initialized():
            return False
        address = self.address or os.environ.get("RAY_ADDRESS")
        kwargs: dict[str, Any] = {"log_to_driver": False, "configure_logging": False}
        try:
            if address:
                ray.init(address=address, **kwargs)
            else:
                ray.init(num_cpus=self.jobs, include_dashboard=False, **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as err:
            where = f"the Ray cluster at {address}" if address else "a local Ray cluster"
            raise BackendUnavailable(
                f"cannot start or reach {where} ({error_line(err)}); check --ray-address "
                "(or RAY_ADDRESS) or use --executor local"
            ) from None
        return True

    def map(
        self, fn: TaskFn, tasks: Sequence[Any], on_result: ResultFn | None = None
    ) -> list[Outcome]:
        """Submit every task, then collect them as they finish."""
        import ray  # optional [ray] extra
        from ray.exceptions import RayError, RayTaskError  # optional [ray] extra

        started = self._connect()
        try:
            remote = ray.remote(num_cpus=1, max_retries=self.max_retries)(_ray_call)
            refs = {remote.remote(fn, t): i for i, t in enumerate(tasks)}
            outcomes: dict[int, Outcome] = {}
            waiting = list(refs)
            while waiting:
                ready, waiting = ray.wait(waiting, num_returns=1)
                i = refs[ready[0]]
                try:
                    o = Outcome(tasks[i], result=ray.get(ready[0]))
                except RayTaskError as err:  # the task raised: report its own exception
                    cause = err.cause if err.cause is not None else err
                    o = Outcome(tasks[i], error=error_line(cause))
                except RayError as err:  # the worker died more often than max_retries
                    o = Outcome(tasks[i], error=error_line(err), attempts=self.max_retries + 1)
                outcomes[i] = o
                if on_result is not None:
                    on_result(o)
            return [outcomes[i] for i in range(len(tasks))]
        finally:
            if started:
                ray.shutdown()


def make_executor(
    name: str, jobs: int | None = None, max_retries: int = 2, ray_address: str | None = None
) -> Executor:
    """The executor called ``name`` (``sequential``, ``local`` or ``ray``).

    Args:
        name: Executor name.
        jobs: Parallel runs (default: cores).
        max_retries: Retries of a run whose worker died.
        ray_address: Ray only: an existing cluster to connect to.

    Raises:
        UserError: an unknown name, ``jobs < 1``, or a Ray address without ``--executor ray``.
    """
    if name != "ray" and ray_address:
        raise UserError("--ray-address needs --executor ray")
    if name == "ray":
        return RayExecutor(jobs, max_retries, address=ray_address)
    classes = {c.name: c for c in (SequentialExecutor, LocalExecutor)}
    if name not in classes:
        raise UserError(f"unknown executor {name!r}; choose one of local, ray, sequential")
    return classes[name](jobs, max_retries)
