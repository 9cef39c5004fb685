"""CSP interpolation: the position demand of every loop tick between SYNC targets.

A *segment* is ``r`` loop ticks (``r`` = loop cycles per SYNC period). It starts at a segment
boundary (PLL drive: every ``r`` ticks on the drive's own grid; drive without PLL: the first
tick after each SYNC) from wherever the demand is, toward the target the SYNC latched, and
reaches it on its last tick: tick ``m = 1..r`` of the segment has ``f = m / r``.

- ``linear`` (default): ``demand = a + f * (b - a)``; DesVel = ``(b - a) / r`` [counts/tick]
  over the segment (a staircase from segment to segment), DesAcc = the velocity step spread
  over the segment, ``(v_k - v_{k-1}) / r`` [counts/tick²]. The feedforward lead is not used
  (the drive does not know the next target).
- ``parabola`` (the old drive's): through the last three targets ``p2, p1, p0`` at ``f = -1, 0,
  1``; DesVel/DesAcc are its derivatives, the velocity ``lead`` ticks ahead.

No new target at a boundary (a late or lost SYNC): ``hold`` keeps the demand where it is,
``extrapolate`` continues with the last segment's velocity. The torque offset latched with a
target is held over its segment (zero-order hold per SYNC period).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Latch:
    """What a SYNC took from the RPDO buffer: target [counts] and torque offset [per mille]."""

    target: float
    offset: int


class Interpolator:
    """The demand per tick (module docstring). ``next_demand()`` once per CSP tick."""

    def __init__(self, kind: str, late: str, hold_counts: float, r: int) -> None:
        self.kind = kind
        self.late = late
        self.reset(hold_counts, r)

    def reset(self, hold_counts: float, r: int) -> None:
        """Stand still at ``hold_counts`` (on enabling, on a mode change)."""
        self.r = max(int(r), 1)
        self.m = self.r  # the present segment is over
        self.a = self.b = self.demand = float(hold_counts)
        self.history = (self.demand, self.demand, self.demand)  # p2, p1, p0
        self.vel = 0.0
        self.acc = 0.0
        self.offset = 0
        #: segments started without a new target (late SYNC)
        self.missed = 0

    def start(self, latch: Latch | None) -> None:
        """Start a segment toward ``latch`` (None: no new target, hold or extrapolate)."""
        a = self.demand
        if latch is not None:
            target = latch.target
            self.offset = latch.offset
        else:
            self.missed += 1
            target = a if self.late == "hold" else a + self.vel * self.r
        v_old = self.vel
        self.a, self.b, self.m = a, target, 0
        p2, p1, p0 = self.history
        self.history = (p1, p0, target)
        if self.kind == "linear":
            self.vel = (target - a) / self.r
            self.acc = (self.vel - v_old) / self.r

    def next_demand(self, lead_ticks: float = 0.0) -> float:
        """The demand of the coming tick [counts]; ``self.vel``/``self.acc`` are its DesVel
        [counts/tick] and DesAcc [counts/tick²] afterwards."""
        if self.m >= self.r:
            self.start(None)
        self.m += 1
        f = self.m / self.r
        if self.kind == "linear":
            self.demand = self.a + f * (self.b - self.a)
            return self.demand
        p2, p1, p0 = self.history
        c1, c2 = 0.5 * (p0 - p2), 0.5 * (p0 - 2.0 * p1 + p2)
        r = self.r
        self.demand = p1 + f * (c1 + f * c2)
        self.vel = (c1 + 2.0 * c2 * (f + lead_ticks / r)) / r
        self.acc = 2.0 * c2 / (r * r)
        return self.demand
