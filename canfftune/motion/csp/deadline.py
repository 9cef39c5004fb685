"""The SYNC on absolute deadlines, never in a burst.

python-can's ``send_periodic`` is the kernel's broadcast manager on SocketCAN and exact on the
simulated bus, but every other interface (a remote bus, most USB adapters) falls back to a
thread that, after a stall of the host, sends the frames it missed back to back to catch up.
A drive takes each SYNC as the start of a new interpolation segment: two SYNCs a fraction of a
period apart make its demand cover a period's travel in a fraction of one, as a burst of
setpoints makes it cover several (across processes at 500 Hz the simulated drive faulted 0x8400
at 955 000 counts/s against 0x607F 666 667 when its hub put setpoints it had read late in one go
on the wire together: the simulator's hub, mended there; that bus has a timer of its own, so
this producer is not what it runs).
:class:`DeadlineSync` sends SYNC ``k`` at ``t0 + k * period``; a deadline it wakes more than
:data:`LATE_SHARE` of a period after is skipped: the drive sees one period without SYNC (it
holds or extrapolates, as for any lost SYNC) and the frames module marks the gap invalid.
"""

from __future__ import annotations

import math
import threading
from typing import Any

import can
import canopen

from ...bus.clock import Clock, is_virtual

#: a SYNC the producer wakes later than this share of a period after its deadline is skipped
LATE_SHARE = 0.25


class DeadlineSync:
    """SYNC frames on ``cob_id`` every ``period_s`` [s] on ``clock``'s absolute grid from a
    thread (module docstring; ``start`` False: the caller runs :meth:`run`); ``sent`` and
    ``skipped`` count the deadlines. ``stop()`` ends it
    (python-can's cyclic task has the same)."""

    def __init__(
        self,
        net: canopen.Network,
        cob_id: int,
        period_s: float,
        clock: Clock,
        start: bool = True,
    ) -> None:
        self.net, self.cob_id, self.period_s, self.clock = net, cob_id, period_s, clock
        self.sent = self.skipped = 0
        #: why the producer stopped by itself (the bus refused a frame), None while it runs
        self.error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self.run, name="canfftune-sync", daemon=True)
        if start:  # else the caller runs run() itself
            self._thread.start()

    def run(self, deadlines: int | None = None) -> None:
        """Send until stopped (or ``deadlines`` deadlines have passed, sent or skipped)."""
        clock, period = self.clock, self.period_s
        t0, k = clock.now(), 0
        while not self._stop.is_set() and (deadlines is None or k < deadlines):
            due = t0 + k * period
            clock.sleep_until(due)
            late = clock.now() - due
            if late > LATE_SHARE * period:  # skip to the next deadline still ahead
                missed = max(1, math.ceil(late / period - LATE_SHARE))
                self.skipped += missed
                k += missed
                continue
            try:
                self.net.send_message(self.cob_id, b"")
            except (can.CanError, OSError) as err:  # no traceback from a thread: the SYNC
                self.error = str(err)  # stops, the frames' counts refuse the move
                return
            self.sent += 1
            k += 1

    def stop(self) -> None:
        """Stop sending (idempotent; waits for the thread unless called from it)."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)


def _native_periodic(bus: Any) -> bool:
    """Whether the bus times periodic frames itself (not python-can's catch-up thread)."""
    own = getattr(type(bus), "_send_periodic_internal", None)
    return own is not None and own is not can.BusABC._send_periodic_internal


def periodic_sync(net: canopen.Network, cob_id: int, period_s: float, clock: Clock) -> Any:
    """The periodic SYNC: the bus' own timer where it has one (or on a virtual clock: the
    simulated bus is exact), else :class:`DeadlineSync`. Returns a task with ``stop()``."""
    if is_virtual(clock) or _native_periodic(net.bus):
        return net.send_periodic(cob_id, b"", period_s)
    return DeadlineSync(net, cob_id, period_s, clock)
