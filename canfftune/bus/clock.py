"""The clock every wait goes through: ``now()`` [s] and ``sleep_until(t)``.

Every wait of the tool (the table path's poll loop, the CSP stream's SYNC pacing, the CiA 402
and recorder waits of the drive, the wait for an SDO answer) goes through a :class:`Clock`, so a
test or a simulation can pass its own instead of the real monotonic clock. A *virtual* clock
(``clock.virtual`` is True: a simulation in which time passes only while the tool waits on the
clock) is waited on in small steps, also for an SDO answer (:class:`ClockQueue`), so that the
simulated drive can answer, or time out, in its own time.
"""

from __future__ import annotations

import queue
import time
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
        convert their hardware clocks to it)."""
        return time.monotonic() - time.time()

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
    an item arrives or ``timeout`` [s] of the clock's time has passed."""

    def __init__(self, clock: Clock) -> None:
        super().__init__()
        self.clock = clock

    def get(self, block: bool = True, timeout: float | None = None) -> Any:
        """An item; ``queue.Empty`` once ``timeout`` [s of the clock] passed without one."""
        clock = self.clock
        if not block or not is_virtual(clock):
            return super().get(block, timeout)
        drain = getattr(clock, "drain", None)
        deadline = clock.now() + (60.0 if timeout is None else timeout)
        while True:
            try:
                return super().get_nowait()
            except queue.Empty:
                pass
            if drain is not None:
                drain()
                try:
                    return super().get_nowait()
                except queue.Empty:
                    pass
            now = clock.now()
            if now >= deadline:
                raise queue.Empty
            clock.sleep_until(min(deadline, now + VIRTUAL_STEP_S))
