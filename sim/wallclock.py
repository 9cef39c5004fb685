"""The wall clock's offset from the monotonic one, read so that a preemption cannot spoil it.

The simulated world runs on :func:`time.monotonic`; python-can stamps frames on
:func:`time.time`. Converting between them per frame as ``time.time() - time.monotonic()``
puts any thread switch or preemption between the two reads into the frame's timestamp: under
load a few per run, of 50 µs to milliseconds (a SYNC period 189 µs off nominal on a 1 Mbit/s
wire, where arbitration alone can move a SYNC by at most one frame, ~135 µs).
"""

from __future__ import annotations

import math
import time

#: bracketed reads per call; the tightest is kept
READS = 3


def wall_minus_monotonic() -> float:
    """``time.time() - time.monotonic()`` [s]: of :data:`READS` reads of monotonic, wall,
    monotonic, the one whose two monotonic reads lie closest together, against their mean."""
    best_gap, best = math.inf, 0.0
    for _ in range(READS):
        m1 = time.monotonic()
        w = time.time()
        m2 = time.monotonic()
        if m2 - m1 < best_gap:
            best_gap, best = m2 - m1, w - 0.5 * (m1 + m2)
    return best
