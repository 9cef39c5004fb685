"""The drive's own limits for the duration of a run: CiA 402's max current (0x6073, per mille
of the motor rated current 0x6075), following error window (0x6065), software position limits
(0x607D:1/2), max profile velocity (0x607F) and max motor speed (0x6080, rpm).

Each one the profile maps and the drive has is set from ``[limits]`` but never looser than the
drive had it (a run only tightens a drive's protection): the current to ``current_a``, the
window to ``following_error_rad``, the position limits to the start position ± ``travel_rad``,
both speeds to :data:`SPEED_MARGIN` times ``velocity_rad_s`` (the speed of the motor shaft the
position is measured on; the demand's on the CSP path :data:`LATE_SETPOINT_MARGIN` times more).
The values before the run are backed up and written back with the run's other settings
(:mod:`.settings`). What the drive already had also bounds what the run may plan:
:func:`effective_limits`.

Pure arithmetic on plain data (positions in the drive's position units, currents in A); the
drive's I/O is the workflow's.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass

from ..config.profile import Limits
from .settings import Setting

#: the guards a run sets, where the profile maps them (name -> what it limits)
GUARD_NAMES = (
    "max_current",
    "following_error_window",
    "position_limit_min",
    "position_limit_max",
    "max_profile_velocity",
    "max_motor_speed",
)
#: the speed guards sit this far above the speed limit (a following axis overshoots a little)
SPEED_MARGIN = 1.2
#: on the CSP path the demand's speed guard (0x607F) sits this much higher again: a setpoint
#: that reaches the drive one SYNC late is taken at the next SYNC, and the drive's interpolation
#: covers two periods' travel in one (twice the speed for a period; the motor does not follow
#: that step, so 0x6080 on the measured speed keeps the SPEED_MARGIN alone)
LATE_SETPOINT_MARGIN = 2.0
#: 0x6065 = 0xFFFFFFFF switches the following-error supervision off (CiA 402)
WINDOW_OFF = 0xFFFFFFFF
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1


@dataclass(frozen=True)
class GuardInputs:
    """What the guards are computed from: the profile's ``limits``, the drive's position units
    per rad, where the axis stands [position units], the motor rated current 0x6075 [mA] (None:
    not known, 0x6073 is then not set), the values before the run (name -> drive units) and
    whether the host streams the setpoints (CSP: :data:`LATE_SETPOINT_MARGIN`)."""

    limits: Limits
    units_per_rad: float
    start: int
    rated_current_ma: float | None
    before: Mapping[str, float | int]
    streamed: bool = False


def before_values(settings: tuple[Setting, ...]) -> dict[str, float | int]:
    """The guards' values before the run, by name, from the run's backed-up settings."""
    return {s.name: s.value for s in settings if s.name in GUARD_NAMES}


def _clamp32(x: float) -> int:
    return int(min(max(x, INT32_MIN), INT32_MAX))


def position_window(g: GuardInputs) -> tuple[int, int]:
    """The software position limits of the run [position units]: the start ± the travel,
    inside the drive's own where it has active ones (min < max; min >= max: none)."""
    reach = math.ceil(g.limits.travel_rad * g.units_per_rad)
    lo, hi = _clamp32(g.start - reach), _clamp32(g.start + reach)
    old_lo, old_hi = g.before.get("position_limit_min"), g.before.get("position_limit_max")
    if old_lo is not None and old_hi is not None and old_lo < old_hi:
        lo, hi = max(lo, int(old_lo)), min(hi, int(old_hi))
    return lo, hi


def guard_values(g: GuardInputs) -> dict[str, int]:
    """The value of each guard the drive has (it was backed up, :func:`before_values`) for the
    run, in drive units (module docstring)."""
    lim = g.limits
    want: dict[str, int] = {}
    if g.rated_current_ma:
        want["max_current"] = math.floor(lim.current_a * 1e6 / g.rated_current_ma)
    if lim.following_error_rad is not None:
        want["following_error_window"] = round(lim.following_error_rad * g.units_per_rad)
    speed = SPEED_MARGIN * lim.velocity_rad_s
    demand = speed * (LATE_SETPOINT_MARGIN if g.streamed else 1.0)
    want["max_profile_velocity"] = math.ceil(demand * g.units_per_rad)
    want["max_motor_speed"] = math.ceil(speed * 60.0 / (2.0 * math.pi))
    out = {n: min(v, int(g.before[n])) for n, v in want.items() if n in g.before}
    lo, hi = position_window(g)
    for name, value in (("position_limit_min", lo), ("position_limit_max", hi)):
        if name in g.before:
            out[name] = value
    return out


def effective_limits(
    limits: Limits, before: Mapping[str, float | int], units_per_rad: float, rated_ma: float | None
) -> Limits:
    """``limits`` tightened to what the drive had before the run: its max current (0x6073 of
    0x6075) and following error window (0x6065; :data:`WINDOW_OFF`: none), in A and rad."""
    current, window = limits.current_a, limits.following_error_rad
    if rated_ma and "max_current" in before:
        current = min(current, float(before["max_current"]) * rated_ma * 1e-6)
    fe = before.get("following_error_window")
    if fe is not None and int(fe) != WINDOW_OFF:
        drive_rad = float(fe) / units_per_rad
        window = drive_rad if window is None else min(window, drive_rad)
    return dataclasses.replace(limits, current_a=current, following_error_rad=window)
