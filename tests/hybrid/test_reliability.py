"""BackendCaller: a backend object whose call hung is never called again."""

import threading

from qnm_hw.hardware.reliability import BackendCaller


class Device:
    """A backend object whose first call hangs until released, then returns (late)."""

    made = 0

    def __init__(self, hang: bool) -> None:
        Device.made += 1
        self.id = Device.made
        self.hang = hang
        self.release = threading.Event()
        self.closed = threading.Event()
        self.calls = 0
        self.late_result = None

    def work(self) -> int:
        self.calls += 1
        if self.hang:
            self.release.wait(timeout=60)
            self.late_result = self.id
        return self.id

    def close(self) -> None:
        self.closed.set()


def test_after_a_timeout_the_hung_object_is_abandoned_for_a_fresh_one():
    made: list[Device] = []
    fresh: list[Device] = []

    def make(old):
        made.append(Device(hang=old is None))  # only the first object hangs
        return made[-1]

    caller = BackendCaller(make, on_fresh=fresh.append)
    first = caller.resource
    # The hang is held by an event, so the first try times out whatever the machine's speed;
    # the timeout is generous so that the fresh object's immediate answer always arrives.
    out = caller.call(lambda d: d.work(), retries=1, timeout_s=1.0, backoff_s=0.0)
    # The retry went to a fresh object, not to the one still inside the hung call.
    assert out.ok and out.value == made[1].id and out.attempts == 2
    assert caller.resource is made[1] and caller.replaced == 1 and fresh == [made[1]]
    assert first.calls == 1
    # The abandoned object is closed only once its call has returned, and never called again.
    assert not first.closed.is_set()
    first.release.set()
    assert first.closed.wait(timeout=30)
    assert first.late_result == first.id
    assert caller.call(lambda d: d.work(), retries=0, timeout_s=5).value == made[1].id
    assert first.calls == 1 and len(made) == 2
    caller.close()
    assert made[1].closed.is_set()


def test_every_try_timing_out_gives_up_with_fresh_objects_each_time():
    made: list[Device] = []

    def make(old):
        made.append(Device(hang=True))
        return made[-1]

    caller = BackendCaller(make)
    out = caller.call(lambda d: d.work(), retries=2, timeout_s=0.05, backoff_s=0.0)
    assert not out.ok and out.timed_out and out.attempts == 3
    assert [d.calls for d in made] == [1, 1, 1, 0]  # three hung objects, a fourth ready
    for d in made:
        d.release.set()
    caller.close()
