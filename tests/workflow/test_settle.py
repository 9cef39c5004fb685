import math

import numpy as np
import pytest

from canfftune.drive.recording import Recording
from canfftune.identify.loop import LoopResponse
from canfftune.planning.trajectory import Trajectory
from canfftune.workflow.settle import (
    SETTLE_HOLD_S,
    SETTLE_MAX_S,
    move_part,
    settle_time_s,
    settling,
    slowest_time_constant_s,
    with_settle,
)

FS = 1000.0


def _response(*poles: float) -> LoopResponse:
    return LoopResponse((1e-6,), tuple(np.poly(poles)), 0, FS, 0.999, 0.0)


def test_the_slowest_pole_sets_the_time_constant():
    # a pole at exp(-1/(fs*tau)) with tau 0.2 s beside a fast one
    slow = math.exp(-1.0 / (FS * 0.2))
    assert slowest_time_constant_s(_response(0.5, slow)) == pytest.approx(0.2)
    assert slowest_time_constant_s(_response(1.01)) == math.inf
    # 5 % of the start after ln(20) time constants, held for SETTLE_HOLD_S
    assert settle_time_s(_response(0.5, slow)) == pytest.approx(0.2 * math.log(20) + SETTLE_HOLD_S)
    assert settle_time_s(_response(0.9999999)) == SETTLE_MAX_S
    assert settle_time_s(None) == SETTLE_MAX_S


def _move() -> Trajectory:
    n = 201
    pos = np.concatenate([np.linspace(0.0, 1.0, n), np.ones(50)])
    return Trajectory(FS, pos, np.gradient(pos, 1 / FS), np.zeros(pos.size))


def test_with_settle_appends_a_standstill_after_the_demand_stopped():
    m = _move()  # stops at sample 200, 50 samples of standstill after it
    longer = with_settle(m, 1.0)
    assert len(longer) == 201 + 1000 and np.all(longer.position_rad[200:] == 1.0)
    assert with_settle(m, 0.03) is m  # its own standstill is long enough
    assert len(
        move_part(_recording(longer.position_rad, longer.position_rad), len(m)).channels[
            "position_demand"
        ]
    ) == len(m)


def _recording(demand, actual) -> Recording:
    return Recording(FS, {"position_demand": np.asarray(demand), "position_actual": actual})


def test_settling_finds_when_the_error_entered_the_band_for_good():
    demand = np.concatenate([np.linspace(0, 1000, 101), np.full(2000, 1000.0)])
    t = np.arange(2000) / FS
    after = 400.0 * np.exp(-t / 0.1) * np.cos(2 * np.pi * 2 * t)  # rings out
    actual = demand - np.concatenate([np.full(101, 400.0), after])
    s = settling(_recording(demand, actual))
    assert s.band_counts == pytest.approx(20.0)
    inside = np.abs(after) <= 20.0
    first = next(k for k in range(after.size) if inside[k:].all())
    assert s.settled_after_s == pytest.approx((first + 1) / FS)  # the stop: sample 100
    assert "settled" in s.describe("the move") and "had not" not in s.describe("the move")


def test_an_error_still_ringing_at_the_end_is_not_settled():
    demand = np.concatenate([np.linspace(0, 1000, 101), np.full(300, 1000.0)])
    t = np.arange(300) / FS
    actual = demand - np.concatenate([np.full(101, 400.0), 400.0 * np.cos(2 * np.pi * 2 * t)])
    s = settling(_recording(demand, actual))
    assert s.settled_after_s is None and s.end_speed_counts_s > 0
    assert s.describe("the move").startswith("the move had not settled 0.30 s after")


def test_a_pass_through_the_band_is_not_settling():
    # the error crosses zero in the last SETTLE_HOLD_S / 2: inside the band, but only briefly
    demand = np.concatenate([np.linspace(0, 1000, 101), np.full(500, 1000.0)])
    t = np.arange(500) / FS
    ring = 300.0 * np.sin(2 * np.pi * (t - t[-1] + SETTLE_HOLD_S / 4) / (4 * SETTLE_HOLD_S))
    actual = demand - np.concatenate([np.full(101, 400.0), ring])
    assert settling(_recording(demand, actual)).settled_after_s is None
