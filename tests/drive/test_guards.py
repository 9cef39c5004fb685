"""The drive's own limits for a run: tightened from [limits], never loosened (issue 14)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from canfftune.config.profile import load_profile
from canfftune.drive.guards import (
    WINDOW_OFF,
    GuardInputs,
    effective_limits,
    guard_values,
    position_window,
)

LIMITS = load_profile("profiles/paper-axis.toml").limits  # 400 rad, 250 rad/s, 25 A, 60 rad
PER_RAD = 10000 / (2 * math.pi)
FACTORY = {
    "max_current": 3000,  # per mille of 10 A: 30 A
    "following_error_window": WINDOW_OFF,
    "position_limit_min": -(2**31),
    "position_limit_max": 2**31 - 1,
    "max_profile_velocity": 666667,
    "max_motor_speed": 4000,
}


def inputs(before=FACTORY, start=1000, **limits):
    return GuardInputs(dataclasses.replace(LIMITS, **limits), PER_RAD, start, 10000.0, dict(before))


def test_each_guard_is_set_from_the_limits():
    v = guard_values(inputs())
    assert v["max_current"] == 2500  # 25 A of 10 A rated
    assert v["following_error_window"] == round(60 * PER_RAD)
    reach = math.ceil(400 * PER_RAD)
    assert (v["position_limit_min"], v["position_limit_max"]) == (1000 - reach, 1000 + reach)
    assert v["max_profile_velocity"] == math.ceil(1.2 * 250 * PER_RAD)
    assert v["max_motor_speed"] == math.ceil(1.2 * 250 * 60 / (2 * math.pi))


def test_a_tighter_drive_keeps_its_own_values():
    tight = {
        **FACTORY,
        "max_current": 1000,
        "following_error_window": 2000,
        "position_limit_min": -5000,
        "position_limit_max": 7000,
        "max_motor_speed": 1000,
    }
    v = guard_values(inputs(tight))
    assert v["max_current"] == 1000 and v["following_error_window"] == 2000
    assert (v["position_limit_min"], v["position_limit_max"]) == (-5000, 7000)
    assert v["max_motor_speed"] == 1000


def test_only_the_guards_the_drive_has_are_written():
    v = guard_values(inputs({"max_current": 3000}))
    assert set(v) == {"max_current"}


def test_position_limits_that_are_off_are_replaced_by_the_travel_window():
    off = {**FACTORY, "position_limit_min": 0, "position_limit_max": 0}
    lo, hi = position_window(inputs(off, start=-7))
    reach = math.ceil(400 * PER_RAD)
    assert (lo, hi) == (-7 - reach, -7 + reach)


def test_the_drive_bounds_what_the_run_may_plan():
    tight = {**FACTORY, "max_current": 800, "following_error_window": 2000}
    lim = effective_limits(LIMITS, tight, PER_RAD, 10000.0)
    assert lim.current_a == pytest.approx(8.0)
    assert lim.following_error_rad == pytest.approx(2000 / PER_RAD)
    assert effective_limits(LIMITS, FACTORY, PER_RAD, 10000.0).following_error_rad == 60.0


def test_streamed_setpoints_leave_the_demand_room_for_one_late_setpoint():
    table = guard_values(inputs())
    csp = guard_values(dataclasses.replace(inputs(), streamed=True))
    # 1.2 x 250 rad/s on the measured speed on both paths; the demand's guard twice that on
    # CSP (a setpoint one SYNC late is covered in one period), never above the drive's own
    assert csp["max_motor_speed"] == table["max_motor_speed"] == math.ceil(300 * 60 / (2 * math.pi))
    assert table["max_profile_velocity"] == math.ceil(300 * PER_RAD)
    assert csp["max_profile_velocity"] == min(math.ceil(600 * PER_RAD), 666667)
