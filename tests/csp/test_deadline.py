"""The SYNC producer on absolute deadlines: a stall of the host skips deadlines, never sends
the missed frames in a burst; and the frames module keeps the grid across a skipped SYNC."""

from __future__ import annotations

import math
from typing import Any, cast

import can
import numpy as np
import pytest

from canfftune.motion.csp.deadline import LATE_SHARE, DeadlineSync
from canfftune.motion.csp.frames import _fill_gaps, _grid_offsets, _slots

PERIOD = 0.002


class StallingClock:
    """Time that passes only in sleeps, with a stall of ``stall_s`` at the ``at``-th one."""

    def __init__(self, at: int, stall_s: float) -> None:
        self.t, self.calls, self.at, self.stall_s = 100.0, 0, at, stall_s

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        self.calls += 1
        self.t = max(self.t, t) + (self.stall_s if self.calls == self.at else 0.0)


class Net:
    def __init__(self, clock: StallingClock, fail_after: int | None = None) -> None:
        self.clock, self.sent, self.fail_after = clock, list[float](), fail_after

    def send_message(self, cob_id: int, data: bytes) -> None:
        if self.fail_after is not None and len(self.sent) >= self.fail_after:
            raise can.CanOperationError("transmit buffer full")
        self.sent.append(self.clock.now())


def _producer(clock: StallingClock) -> tuple[DeadlineSync, Net]:
    net = Net(clock)
    sync = DeadlineSync(cast(Any, net), 0x80, PERIOD, clock, start=False)  # run() here
    return sync, net


@pytest.mark.parametrize("stall_periods", [0.1, 0.3, 3.6, 20.2])
def test_a_stall_skips_deadlines_and_never_bunches_frames(stall_periods):
    clock = StallingClock(10, stall_periods * PERIOD)
    sync, net = _producer(clock)
    sync.run(deadlines=100)
    t = np.asarray(net.sent)
    assert np.min(np.diff(t)) >= (1 - LATE_SHARE) * PERIOD - 1e-12  # no burst
    late = (t - t[0]) / PERIOD - np.rint((t - t[0]) / PERIOD)
    assert np.max(np.abs(late)) <= LATE_SHARE + 1e-9  # every frame near its own deadline
    assert sync.sent + sync.skipped == 100
    # the deadlines passed more than a quarter period before it woke
    assert sync.skipped == (
        0 if stall_periods <= LATE_SHARE else math.ceil(stall_periods - LATE_SHARE)
    )


def test_a_bus_that_refuses_a_frame_stops_the_producer_without_a_traceback():
    clock = StallingClock(0, 0.0)
    net = Net(clock, fail_after=5)
    sync = DeadlineSync(cast(Any, net), 0x80, PERIOD, clock, start=False)
    sync.run(deadlines=100)
    assert sync.sent == 5 and sync.error == "transmit buffer full"


def test_a_skipped_sync_leaves_an_invalid_slot_and_the_grid_intact():
    t = 5.0 + PERIOD * np.array([0, 1, 2, 3, 5, 6, 7, 10, 11], dtype=float)
    t += np.random.default_rng(3).normal(0, 20e-6, t.size)
    slots = _slots(t, PERIOD)
    assert slots.tolist() == [0, 1, 2, 3, 5, 6, 7, 10, 11]
    assert np.max(np.abs(_grid_offsets(t, slots))) < 1e-4
    cols = {"position_actual": np.arange(9, dtype=float) * 10.0}
    latched = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8])
    held = latched * 100.0
    valid = np.ones(9, dtype=bool)
    filled, lat, hel, ok = _fill_gaps(slots, cols, latched, held, valid)
    assert lat.tolist() == [0, 1, 2, 3, 3, 4, 5, 6, 6, 6, 7, 8]
    assert hel[4] == 300.0 and filled["position_actual"][4] == 35.0
    assert np.flatnonzero(~ok).tolist() == [4, 5, 8, 9, 10]  # empty slots and the SYNC after
