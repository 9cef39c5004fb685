"""A test program designed from the axis' limits alone (when a profile has no [program]).

Three out-and-back segments at about 25 %, 60 % and 100 % of the usable speed, so viscous
friction is seen at several speeds; constant acceleration at half and full usable acceleration
for the inertia; reversals for Coulomb friction and constant torque. Every limit keeps a margin
(default 20 %): travel, velocity, acceleration, jerk and, when a rough inertia is known, the
current. Pure arithmetic, SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .scurve import MoveLimits

#: constant-velocity time wanted in each move [s] (B); shortened when the travel is short
CRUISE_S = 0.5
#: shortest acceptable cruise [s]; below it the speed is lowered instead
MIN_CRUISE_S = 0.15
#: jerk phase length wanted [s] (smooth for the position loop, short enough for J)
JERK_PHASE_S = 0.02


@dataclass(frozen=True)
class MoveSpec:
    """One rest-to-rest move: distance [rad] and its velocity/acceleration/jerk limits (SI)."""

    distance_rad: float
    velocity_rad_s: float
    acceleration_rad_s2: float
    jerk_rad_s3: float


@dataclass(frozen=True)
class Design:
    """A designed program: its segments, validation move, dwell and rest [s], and what limited
    it (for the printout)."""

    segments: tuple[MoveSpec, ...]
    validation: MoveSpec
    dwell_s: float
    rest_s: float
    notes: tuple[str, ...]


def _move(v: float, a: float, j: float, travel: float, cruise_s: float) -> MoveSpec:
    """A move reaching ``v`` with ``cruise_s`` of constant speed, shortened (then slowed) to fit
    ``travel``."""
    for _ in range(60):
        accel_time = v / a + a / j  # time to reach v with jerk-limited ramps (a reached)
        if v / a < a / j:  # a not reached: triangular acceleration
            accel_time = 2.0 * math.sqrt(v / j)
        for c in (cruise_s, MIN_CRUISE_S):
            d = v * (accel_time + c)
            if d <= travel:
                return MoveSpec(d, v, a, j)
        v *= 0.8
    raise ValueError(f"travel {travel:.3g} rad is too short for any useful test move")


def design_program(
    travel_rad: float,
    limits: MoveLimits,
    current_a: float,
    kt_nm_per_a: float,
    rough_inertia_kgm2: float | None = None,
    rough_torque_nm: float = 0.0,
    margin: float = 0.2,
) -> Design:
    """Design the 3-segment test program and the validation move inside every limit (travel
    [rad], speed, acceleration and jerk ``limits``, the current [A] through Kt [N·m/A]), each
    reduced by ``margin`` (0.2 = 20 %). With a rough inertia [kg·m²] (and a rough friction +
    gravity torque [N·m]) the acceleration is also kept within the current limit."""
    keep = 1.0 - margin
    travel, v_max, a_max, j_max = (
        keep * x
        for x in (
            travel_rad,
            limits.velocity_rad_s,
            limits.acceleration_rad_s2,
            limits.jerk_rad_s3,
        )
    )
    notes = []
    if rough_inertia_kgm2 is not None and rough_inertia_kgm2 > 0:
        a_current = (keep * current_a * kt_nm_per_a - abs(rough_torque_nm)) / rough_inertia_kgm2
        if a_current <= 0:
            raise ValueError(
                f"the current limit {current_a} A cannot even hold the rough torque "
                f"{rough_torque_nm} N·m with Kt {kt_nm_per_a} N·m/A"
            )
        if a_current < a_max:
            notes.append(
                f"acceleration limited by the current: {a_current:.4g} rad/s² "
                f"(rough J {rough_inertia_kgm2:g} kg·m²)"
            )
            a_max = a_current
    else:
        notes.append("no rough inertia in [limits]: current not checked in advance")

    def seg(v: float, a: float) -> MoveSpec:
        return _move(v, a, min(j_max, a / JERK_PHASE_S), travel, CRUISE_S)

    top = seg(v_max, 0.5 * a_max)  # the fastest segment sets the speed scale for the others
    if top.velocity_rad_s < v_max:
        notes.append(f"speed limited by the travel: {top.velocity_rad_s:.4g} rad/s")
    moves = [seg(0.25 * top.velocity_rad_s, 0.5 * a_max), seg(0.6 * top.velocity_rad_s, a_max), top]
    a_val = 0.5 * a_max
    validation = _move(v_max, a_val, min(j_max, a_val / 0.03), travel, 1.0)
    return Design(tuple(moves), validation, dwell_s=0.05, rest_s=0.1, notes=tuple(notes))
