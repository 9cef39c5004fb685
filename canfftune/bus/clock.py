"""The clock the motion paths pace and time out with: ``now()`` [s] and ``sleep_until(t)``.

Every wait of a motion path (the table path's poll loop, the CSP stream's SYNC pacing, the CiA
402 and recorder waits of the drive) goes through a :class:`Clock`, so a test or a simulation can
pass its own (virtual time, a scripted interrupt) instead of the real monotonic clock.
"""

from __future__ import annotations

import time
from typing import Protocol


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
