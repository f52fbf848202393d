"""Lockstep: jobs one at a time, meeting at batch points, each group run once on its items."""

from __future__ import annotations

import threading

import pytest

from qnm_hw.core.lockstep import Lockstep, Member


class _Recorder:
    """A group function that doubles its items and records each call's items and thread."""

    def __init__(self) -> None:
        self.calls: list[list[int]] = []
        self.threads: list[str] = []

    def __call__(self, items: list[int]) -> list[int]:
        self.calls.append(list(items))
        self.threads.append(threading.current_thread().name)
        return [2 * x for x in items]


def test_calls_of_every_waiting_job_run_as_one_group_in_job_order():
    double = _Recorder()

    def job(steps: int):
        def run(m: Member) -> list[int]:
            return [m.call("double", double, 10 * m.index + k) for k in range(steps)]

        return run

    # Jobs of different lengths: a group holds whoever still calls.
    ends = Lockstep().run([job(3), job(1), job(2)])
    assert [e.value for e in ends] == [[0, 2, 4], [20], [40, 42]]
    assert double.calls == [[0, 10, 20], [1, 21], [2]]
    # Groups run in a job's thread (its library settings), never in the caller's.
    assert all(name.startswith("lockstep-") for name in double.threads)


def test_different_keys_are_different_groups_and_a_job_waits_only_for_calls():
    a, b = _Recorder(), _Recorder()

    def first(m: Member) -> int:
        return m.call("a", a, 1) + m.call("a", a, 2)

    def second(m: Member) -> int:
        return m.call("b", b, 5)

    ends = Lockstep().run([first, second])
    assert [e.value for e in ends] == [6, 10]
    assert a.calls == [[1], [2]] and b.calls == [[5]]


def test_one_job_runs_at_a_time():
    active, most = 0, 0
    guard = threading.Lock()

    def job(m: Member) -> None:
        nonlocal active, most
        for k in range(20):
            with guard:
                active += 1
                most = max(most, active)
            sum(range(2000))  # some work while holding the baton
            with guard:
                active -= 1
            m.call("k", lambda items: items, k)

    Lockstep().run([job] * 4)
    assert most == 1


def test_a_failing_job_ends_alone_and_a_failing_group_raises_in_each_caller():
    def broken(m: Member) -> None:
        raise ValueError("job broke")

    def bad_group(items: list[int]) -> list[int]:
        raise RuntimeError("group broke")

    def caller(m: Member) -> str:
        with pytest.raises(RuntimeError, match="group broke"):
            m.call("bad", bad_group, m.index)
        return "went on"

    ends = Lockstep().run([broken, caller, caller])
    assert isinstance(ends[0].error, ValueError)
    assert [e.value for e in ends[1:]] == ["went on", "went on"]


def test_groups_left_by_a_finished_job_run_in_a_waiting_jobs_thread():
    double = _Recorder()

    def caller(m: Member) -> int:
        return m.call("double", double, 3)

    def quick(m: Member) -> None:
        return None

    # Job 1 ends the first round having finished: job 0 runs the group.
    ends = Lockstep().run([caller, quick])
    assert ends[0].value == 6 and double.threads == ["lockstep-0"]
