"""The setpoint grid of the CSP stream: a setpoint whose send returned after the SYNC that
should latch it is taken to have missed it, so the next one waits a period (the drive
holds one period) instead of overwriting it before any SYNC latched it (a double step)."""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import pytest

from canfftune.motion.csp.stream import (
    ARRIVAL_GUARD_S,
    SETPOINT_LEAD_S,
    Capture,
    Pacing,
    StreamLog,
    _grid,
)

PERIOD = 0.002
T0 = 10.0


class SlowSendClock:
    """Time that passes in sleeps and in sends; the ``at``-th send takes ``send_s``."""

    def __init__(self, at: int, send_s: float) -> None:
        self.t, self.at, self.send_s, self.sends = T0, at, send_s, 0

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        self.t = max(self.t, t)


class Net:
    """Records when each setpoint reached the bus (its send returned)."""

    def __init__(self, clock: SlowSendClock) -> None:
        self.clock, self.arrived = clock, list[float]()

    def send_message(self, cob_id: int, data: bytes) -> None:
        c = self.clock
        c.sends += 1
        if c.sends == c.at:
            c.t += c.send_s
        self.arrived.append(c.t)


def _latched(arrived: list[float], n_syncs: int) -> np.ndarray:
    """Per SYNC ``k`` (at ``T0 + k * PERIOD``), the setpoint it latched: the last one on the
    bus before it (setpoint 0 went out before SYNC 0)."""
    sync_t = T0 + PERIOD * np.arange(n_syncs)
    return np.searchsorted(np.r_[T0 - PERIOD / 2, arrived], sync_t, side="left") - 1


@pytest.mark.parametrize("send_periods", [0.0, 0.6, 0.8, 0.95, 1.3, 2.7])
def test_a_send_that_returns_late_never_lets_a_setpoint_be_skipped(send_periods):
    clock = SlowSendClock(at=20, send_s=send_periods * PERIOD)
    net = Net(clock)
    n = 60
    log = StreamLog(PERIOD)
    pace = Pacing(cast(Any, clock), lambda done, total: None, lambda: None)
    payloads = [(0x201, bytes(8 * n), 8)]
    slot = _grid(cast(Any, net), payloads, n, Capture(1), pace, log, lambda k: T0 + k * PERIOD)
    latched = _latched(net.arrived, slot + 1)  # SYNCs 0..slot: the last one latches n - 1
    steps = np.diff(latched)
    assert set(steps.tolist()) <= {0, 1}  # held at most, never a setpoint skipped
    assert latched[-1] == n - 1  # every setpoint was latched, the last one too
    # held periods: only those the late send needs (its return, or the guard after it was
    # handed over, past the next SYNC)
    lead, guard = SETPOINT_LEAD_S / PERIOD, ARRIVAL_GUARD_S / PERIOD
    assert int(np.sum(steps == 0)) == int(np.floor(lead + max(send_periods, guard)))
