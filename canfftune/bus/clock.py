"""The clock every wait goes through: ``now()`` [s] and ``sleep_until(t)``.

Every wait of the tool (the table path's poll loop, the CSP stream's SYNC pacing, the CiA 402
and recorder waits of the drive, the wait for an SDO answer) goes through a :class:`Clock`, so a
test or a simulation can pass its own instead of the real monotonic clock. A *virtual* clock
(``clock.virtual`` is True: a simulation in which time passes only while the tool waits on the
clock) is waited on in small steps, also for an SDO answer (:class:`ClockQueue`), so that the
simulated drive can answer, or time out, in its own time.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import math
import queue
import sys
import time
from collections.abc import Iterator
from typing import Any, Protocol

#: a wait on a virtual clock advances it in steps of this much [s]
VIRTUAL_STEP_S = 0.001


class Clock(Protocol):
    """A monotonic time source in seconds that can wait."""

    def now(self) -> float:
        """The time [s] (monotonic; the origin is arbitrary)."""
        ...

    def sleep_until(self, t: float) -> None:
        """Return at time ``t`` [s] of :meth:`now` (at once if it has passed)."""
        ...


class MonotonicClock:
    """The real clock: :func:`time.monotonic` and :func:`time.sleep`."""

    virtual = False

    def stamp_offset(self) -> float:
        """This clock minus the time base of received frames' timestamps [s]: python-can
        stamps frames on :func:`time.time` (SocketCAN, virtual, and the vendor interfaces that
        convert their hardware clocks to it). Of three reads of monotonic, wall, monotonic, the
        one whose monotonic reads lie closest together: a thread switch between the two clocks
        (milliseconds on a loaded host) would shift every frame of a stream by its length."""
        best_gap, best = math.inf, 0.0
        for _ in range(3):
            m1 = time.monotonic()
            w = time.time()
            m2 = time.monotonic()
            if m2 - m1 < best_gap:
                best_gap, best = m2 - m1, 0.5 * (m1 + m2) - w
        return best

    def now(self) -> float:
        """:func:`time.monotonic` [s]."""
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        """Sleep until ``time.monotonic() >= t`` (no sleep if it is already past)."""
        delay = t - time.monotonic()
        if delay > 0:
            time.sleep(delay)


#: the default clock of every path and drive
MONOTONIC = MonotonicClock()

#: Linux' prctl options for the calling thread's timer slack (how much later than asked the
#: kernel may end a sleep, to batch wake-ups; 50 µs by default) [ns]
_PR_SET_TIMERSLACK, _PR_GET_TIMERSLACK = 29, 30


@contextlib.contextmanager
def tight_sleeps(slack_ns: int = 1) -> Iterator[None]:
    """While inside, the calling thread's sleeps end within ``slack_ns`` [ns] of their time as
    far as the kernel is concerned (Linux' timer slack; elsewhere nothing changes). Measured
    on the CSP stream's setpoint thread at 1250 Hz across processes on a loaded 2-core machine:
    its wake-ups were 100-130 µs late at the median with the default slack, 40-80 µs with 1 ns."""
    prctl = getattr(ctypes.CDLL(None), "prctl", None) if sys.platform == "linux" else None
    if prctl is None:
        yield
        return
    old = int(prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0))
    prctl(_PR_SET_TIMERSLACK, slack_ns, 0, 0, 0)
    try:
        yield
    finally:
        prctl(_PR_SET_TIMERSLACK, max(old, 0), 0, 0, 0)  # 0: the thread's default again


def stamp_offset(clock: Clock) -> float | None:
    """``clock`` minus the frames' timestamp base [s], None if the clock does not know it."""
    fn = getattr(clock, "stamp_offset", None)
    return float(fn()) if fn is not None else None


def is_virtual(clock: Clock) -> bool:
    """Whether time passes only while the tool waits on ``clock`` (a virtual simulation)."""
    return bool(getattr(clock, "virtual", False))


class ClockQueue(queue.Queue[Any]):
    """A queue whose timed ``get`` waits on a :class:`Clock` (canopen's SDO answers arrive in
    one): on a real clock an ordinary blocking wait; on a virtual clock the frames already
    delivered are taken first, then the clock is advanced in :data:`VIRTUAL_STEP_S` steps until
    an item arrives or ``timeout`` [s] of the clock's time has passed.

    On a virtual clock the items sit in a deque without the queue's lock (appending and popping
    are atomic): the main thread polls it all the time, and a Ctrl-C raised between taking
    the queue's lock and entering its ``with`` block left that lock held, so that the
    rollback's first SDO exchange waited for it forever. On a real clock the lock stays (a
    blocking wait needs it); :meth:`jammed` tells whether an interrupt left it held."""

    def __init__(self, clock: Clock) -> None:
        super().__init__()
        self.clock = clock
        self._virtual = is_virtual(clock)
        self._items: collections.deque[Any] = collections.deque()

    def put(self, item: Any, block: bool = True, timeout: float | None = None) -> None:
        """Add ``item`` (a delivered answer)."""
        if self._virtual:
            self._items.append(item)
        else:
            super().put(item, block, timeout)

    def empty(self) -> bool:
        """Whether no item waits."""
        return not self._items if self._virtual else super().empty()

    def qsize(self) -> int:
        """How many items wait."""
        return len(self._items) if self._virtual else super().qsize()

    def jammed(self) -> bool:
        """Whether the queue's lock is held: by an interrupted put or get (no other thread
        holds it for longer than a few instructions)."""
        return not self._virtual and self.mutex.locked()

    def _take(self) -> Any:
        try:
            return self._items.popleft()
        except IndexError:
            raise queue.Empty from None

    def get(self, block: bool = True, timeout: float | None = None) -> Any:
        """An item; ``queue.Empty`` once ``timeout`` [s of the clock] passed without one."""
        clock = self.clock
        if not self._virtual:
            return super().get(block, timeout)
        if not block:
            return self._take()
        drain = getattr(clock, "drain", None)
        deadline = clock.now() + (60.0 if timeout is None else timeout)
        while True:
            if self._items:
                return self._take()
            if drain is not None:
                drain()
                if self._items:
                    return self._take()
            now = clock.now()
            if now >= deadline:
                raise queue.Empty
            clock.sleep_until(min(deadline, now + VIRTUAL_STEP_S))
