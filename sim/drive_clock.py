"""The drive's own loop clock and the PLL that locks it to SYNC (world time, seconds).

:class:`LoopClock` gives the time of every control-loop tick: the loop runs at ``Fs`` of its own
crystal (``clock_ppm`` off nominal) whether or not SYNC comes. :class:`SyncPll` steers that
clock so that the average SYNC arrives ``phase`` loop cycles after a tick, and keeps the grid of
*segment boundaries* (every ``r`` ticks, ``r`` = loop cycles per SYNC period): the tick after
each expected SYNC, where the interpolator takes over a new target.

The PLL is a second-order loop updated once per SYNC: the phase error ``e`` (arrival minus
expected arrival, wrapped to +-half a SYNC period, clipped to a quarter) lengthens the next
period's ticks by ``kp*e/r`` and the frequency term by ``ki*e/P``, with ``kp = 2*zeta*wn*P``,
``ki = (wn*P)^2``, ``wn = 2*pi*bandwidth``, ``zeta = 0.7``. The first SYNC (or the first after
the lock was lost: no SYNC for 20 periods, or a new period) acquires at once: the next tick is
moved so that this SYNC sits exactly ``phase`` cycles after a tick; for the first second after
that the loop runs at 4 times its bandwidth (to pull in the crystal's frequency offset), then
at its own.
"""

from __future__ import annotations

import math

#: PLL damping
ZETA = 0.7
#: the lock is dropped after this many SYNC periods without a SYNC (then re-acquired)
UNLOCK_PERIODS = 20.0
#: the loop period never moves further than this from the crystal's own period
MAX_PULL = 0.01
#: after acquiring, the loop runs this much wider for ACQUIRE_S seconds
ACQUIRE_GAIN = 4.0
ACQUIRE_S = 1.0


class LoopClock:
    """Tick times of the drive's loop: tick ``n`` at ``anchor + (n - anchor_n) * period``.

    :param fs_hz: Nominal loop rate [Hz].
    :param start_s: World time of tick 0 [s].
    :param ppm: Crystal offset [ppm]: the loop runs at ``fs_hz * (1 + ppm/1e6)``.
    """

    def __init__(self, fs_hz: float, start_s: float, ppm: float = 0.0) -> None:
        self.nominal_s = 1.0 / fs_hz
        self.own_s = self.nominal_s / (1.0 + ppm * 1e-6)
        self.restart(start_s)

    def restart(self, start_s: float) -> None:
        """Power-on: tick 0 at ``start_s`` [s], the crystal's own period."""
        self.period_s = self.own_s
        #: index of the next tick (ticks computed so far)
        self.index = 0
        #: world time of the next tick [s]
        self.next_s = start_s
        self._anchor_s = start_s
        self._anchor_n = 0

    def time_of(self, n: int) -> float:
        """World time of tick ``n`` on the present period (exact for ``n >= index``) [s]."""
        return self._anchor_s + (n - self._anchor_n) * self.period_s

    def step(self) -> None:
        """The next tick has been computed."""
        self.index += 1
        self.next_s = self._anchor_s + (self.index - self._anchor_n) * self.period_s

    def retime(self, period_s: float | None = None, next_s: float | None = None) -> None:
        """From the next tick on: a new period and/or a new time of the next tick."""
        t = self.next_s if next_s is None else next_s
        self._anchor_s, self._anchor_n = t, self.index
        self.next_s = t
        if period_s is not None:
            self.period_s = period_s


class SyncPll:
    """Locks a :class:`LoopClock` to the average SYNC arrival (module docstring).

    :param phase_cycles: Where the SYNC should arrive after a tick [loop cycles, 0..1).
    :param bandwidth_hz: Natural frequency of the loop [Hz].
    """

    def __init__(self, clock: LoopClock, phase_cycles: float, bandwidth_hz: float) -> None:
        self.clock = clock
        self.phase = phase_cycles
        self.bandwidth_hz = bandwidth_hz
        self.locked = False
        #: tick index of a segment boundary; boundaries every ``r`` ticks from it
        self.origin = 0
        self.r = 1
        #: fractional correction of the crystal's period (the PLL's frequency term)
        self.drift = 0.0
        self.last_sync_s = -math.inf
        self.locked_at_s = -math.inf
        #: the last phase error measured [s] (for tests and diagnostics)
        self.error_s = 0.0

    def unlock(self) -> None:
        self.locked = False
        self.drift = 0.0
        self.clock.retime(period_s=self.clock.own_s)

    def is_boundary(self, n: int) -> bool:
        """True if tick ``n`` starts an interpolation segment."""
        return self.locked and (n - self.origin) % self.r == 0

    def on_sync(self, at_s: float, r: int) -> None:
        """A SYNC arrived at ``at_s`` [s]; ``r`` loop cycles per SYNC period. Ticks before
        ``at_s`` have been computed (the next tick is after it)."""
        clock = self.clock
        period_sync = r * clock.own_s
        if self.locked and (r != self.r or at_s - self.last_sync_s > UNLOCK_PERIODS * period_sync):
            self.unlock()
        self.last_sync_s = at_s
        if not self.locked:
            self._acquire(at_s, r)
            return
        t = clock.period_s
        # the first boundary not yet computed, and the SYNC arrival expected for it
        k = -(-(clock.index - self.origin) // r)
        boundary = self.origin + k * r
        expected = clock.time_of(boundary) - (1.0 - self.phase) * t
        period = r * t
        e = at_s - expected
        e -= period * round(e / period)
        self.error_s = e
        e = min(max(e, -0.25 * period), 0.25 * period)
        wide = at_s - self.locked_at_s < ACQUIRE_S
        wp = 2.0 * math.pi * self.bandwidth_hz * period * (ACQUIRE_GAIN if wide else 1.0)
        self.drift = min(max(self.drift + wp * wp * e / period, -MAX_PULL), MAX_PULL)
        new = clock.own_s * (1.0 + self.drift) + 2.0 * ZETA * wp * e / r
        lo, hi = clock.own_s * (1.0 - 2 * MAX_PULL), clock.own_s * (1.0 + 2 * MAX_PULL)
        clock.retime(period_s=min(max(new, lo), hi))

    def _acquire(self, at_s: float, r: int) -> None:
        """Coarse lock: the next tick (1 - phase) cycles after this SYNC, a boundary."""
        clock = self.clock
        clock.retime(period_s=clock.own_s, next_s=at_s + (1.0 - self.phase) * clock.own_s)
        self.origin = clock.index
        self.r = r
        self.drift = 0.0
        self.error_s = 0.0
        self.locked = True
        self.locked_at_s = at_s
