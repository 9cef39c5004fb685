"""The SDO answer queue on a clock (canfftune/bus/clock.py): a Ctrl-C that lands between taking
the queue's lock and entering its block leaves that lock held; on a virtual clock the queue does
without it, on a real clock the rollback gets a fresh queue (SdoClient.unjam). And the tight
sleeps of the CSP stream's thread."""

from __future__ import annotations

import ctypes
import queue
import sys
import threading
import time
from types import SimpleNamespace

import pytest

from canfftune.bus.clock import MONOTONIC, ClockQueue, MonotonicClock, tight_sleeps
from canfftune.bus.sdo import SdoClient
from tests.helpers import PreemptedClocks


class VirtualClock:
    """Time passes only while waiting."""

    virtual = True

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        self.t = max(self.t, t)


def test_a_virtual_clock_queue_works_with_its_lock_left_held():
    clock = VirtualClock()
    q = ClockQueue(clock)
    q.mutex.acquire()  # what an interrupted get or put leaves behind
    try:
        q.put(b"answer")
        assert not q.empty() and q.qsize() == 1 and not q.jammed()
        assert q.get_nowait() == b"answer"
        with pytest.raises(queue.Empty):
            q.get_nowait()
        with pytest.raises(queue.Empty):
            q.get(timeout=0.05)  # on the clock: 50 ms of virtual time
        assert clock.now() == pytest.approx(0.05)
        q.put(b"late")
        assert q.get(timeout=1.0) == b"late"
    finally:
        q.mutex.release()


def test_a_real_clock_queue_with_its_lock_held_is_replaced_for_the_rollback():
    node = SimpleNamespace(sdo=SimpleNamespace(responses=None))
    client = SdoClient(node, clock=MONOTONIC)
    q = node.sdo.responses
    assert isinstance(q, ClockQueue) and not q.jammed()
    client.unjam()
    assert node.sdo.responses is q  # nothing to mend
    q.mutex.acquire()
    try:
        assert q.jammed()
        client.unjam()
        fresh = node.sdo.responses
        assert fresh is not q and isinstance(fresh, ClockQueue) and not fresh.jammed()
        done = threading.Event()

        def answer() -> None:
            fresh.put(b"answer")
            done.set()

        threading.Thread(target=answer).start()
        assert fresh.get(timeout=5.0) == b"answer" and done.wait(5.0)
    finally:
        q.mutex.release()
    node.sdo.responses = queue.Queue()  # canopen swaps in a plain queue with stale answers
    client.unjam()
    assert isinstance(node.sdo.responses, ClockQueue)


@pytest.mark.skipif(sys.platform != "linux", reason="timer slack is Linux'")
def test_tight_sleeps_sets_the_threads_timer_slack_and_restores_it():
    prctl = ctypes.CDLL(None).prctl
    before = prctl(30, 0, 0, 0, 0)  # PR_GET_TIMERSLACK [ns]
    with tight_sleeps():
        assert prctl(30, 0, 0, 0, 0) == 1
    assert prctl(30, 0, 0, 0, 0) == before


def test_the_stamp_offset_survives_a_preemption_between_the_clocks(monkeypatch):
    """A thread switch between reading the two clocks would shift every frame of a stream by
    its length: of three bracketed reads the tightest counts."""
    fake = PreemptedClocks()
    monkeypatch.setattr(time, "monotonic", fake.monotonic)
    monkeypatch.setattr(time, "time", fake.time)
    assert MonotonicClock().stamp_offset() == pytest.approx(-1000.0, abs=1e-6)
