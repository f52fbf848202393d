"""Lockstep: S jobs in one process, one at a time, meeting at batch points.

What a seed-batched sweep runs on (``qnm-hw compare --seed-batch S``): each job (one seed's
whole run, through the same code a solo run uses) runs in a thread of its own, but only one
job runs at any moment (a baton passed in job order), so the jobs never contend for the GIL
and their interleaving is the same on every run. A job that reaches a costly operation it can
share with the others (a learning update) calls :meth:`Member.call` and waits; once every job
still running waits at such a call or has finished, the calls are grouped by their key and
each group is executed by its function once, on all its items together (in job order), in
the thread of the job that came last. Then the jobs continue, one at a time again.

The jobs may be in different phases (one evaluating while another trains, episodes of
different lengths): a group holds whichever jobs wait at that key, so a job is never made to
wait for an operation another job will not reach; it waits only until every other job has
come to a call or an end. What a group function computes for one item must depend on that
item alone; a job's own results are then independent of who else was batched with it.

The shared state a job may touch between calls (globals of the libraries it uses) is touched
by one job at a time, as in a sequential run; per-thread state (torch's grad mode) is each
job's own.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

T = TypeVar("T")

GroupFn = Callable[[list[Any]], list[Any]]
"""A group's function: the items of the jobs waiting at one key -> one result per item."""


@dataclass
class _Request:
    key: Hashable
    fn: GroupFn
    item: Any


@dataclass
class Finished(Generic[T]):
    """How one job ended: its return value, or the exception it raised."""

    value: T | None = None
    error: BaseException | None = None


class Member:
    """One job's handle on its :class:`Lockstep`: where it asks for a batched operation."""

    def __init__(self, index: int, size: int, lockstep: Lockstep) -> None:
        self.index, self.size = index, size
        self._lockstep = lockstep
        self._go = threading.Event()
        self._result: Finished[Any] = Finished()

    def call(self, key: Hashable, fn: GroupFn, item: Any) -> Any:
        """``fn([..., item, ...])[my position]``, batched with the other jobs waiting at ``key``.

        Blocks until the group has run. Raises what ``fn`` raised (every item of a group that
        failed gets the same exception).
        """
        self._lockstep._yield(self, _Request(key, fn, item))
        if self._result.error is not None:
            raise self._result.error
        return self._result.value


class Lockstep:
    """Runs jobs in lockstep (see the module docstring).

    The baton passes from job to job in job order (a round); the job that ends a round (every
    other job waits at a call or has finished) executes the round's groups in its own thread,
    whose settings (one thread per numerical library, as its run set them: these are
    per-thread in OpenMP) are a solo run's, and hands the baton to the first job of the next
    round. One job alone never switches threads.
    """

    def __init__(self) -> None:
        self._members: list[Member] = []
        self._pending: dict[int, _Request] = {}
        self._round: list[int] = []
        self._pos = 0

    def run(self, jobs: Sequence[Callable[[Member], T]]) -> list[Finished[T]]:
        """Run every ``job(member)`` to its end; how each ended, in job order.

        An exception of one job ends that job only; the others run on.
        """
        self._members = [Member(i, len(jobs), self) for i in range(len(jobs))]
        ends: list[Finished[T]] = [Finished() for _ in jobs]

        def body(i: int) -> None:
            self._members[i]._go.wait()
            try:
                ends[i] = Finished(value=jobs[i](self._members[i]))
            except BaseException as err:  # noqa: BLE001 - reported to run()'s caller
                ends[i] = Finished(error=err)
            self._yield(self._members[i], None)

        threads = [
            threading.Thread(target=body, args=(i,), name=f"lockstep-{i}", daemon=True)
            for i in range(len(jobs))
        ]
        for t in threads:
            t.start()
        self._round, self._pos = list(range(len(jobs))), 0
        if jobs:
            self._members[0]._go.set()
        for t in threads:
            t.join()
        return ends

    def _yield(self, member: Member, request: _Request | None) -> None:
        """The baton holder stops (at a call, or at its job's end): pass the baton on.

        Only the baton holder runs this, so the shared state needs no lock; each hand-over is
        an event, which orders the memory of the two threads. A round's groups run in the
        thread of a job that waits at a call (the one that came last, or the first of them
        when the last job had finished), never in a thread whose job is over.
        """
        waiting = request is not None
        if request is not None:
            self._pending[member.index] = request
        self._pos += 1
        while True:
            if self._pos == len(self._round):  # the round is over
                if not waiting and self._pending:  # hand its groups to a waiting job
                    self._members[min(self._pending)]._go.set()
                    return
                self._round, self._pos = self._run_groups(), 0
            if not self._round:
                return  # every job has finished
            nxt = self._round[self._pos]
            if nxt == member.index:
                return  # this job goes on (it leads the next round)
            member._go.clear()
            self._members[nxt]._go.set()
            if not waiting:
                return
            member._go.wait()
            if self._pos != len(self._round):
                return  # woken to go on; else woken to run the round's groups (loop)

    def _run_groups(self) -> list[int]:
        """Execute every waiting call, grouped by key; the jobs that may continue, in order."""
        groups: dict[Hashable, list[int]] = {}
        for i in sorted(self._pending):
            groups.setdefault(self._pending[i].key, []).append(i)
        for idxs in groups.values():
            fn = self._pending[idxs[0]].fn
            try:
                values = fn([self._pending[i].item for i in idxs])
                for i, v in zip(idxs, values, strict=True):
                    self._members[i]._result = Finished(value=v)
            except Exception as err:  # every job of the group raises it at its call
                for i in idxs:
                    self._members[i]._result = Finished(error=err)
        self._pending.clear()
        return sorted(i for idxs in groups.values() for i in idxs)
