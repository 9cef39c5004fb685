"""The identification test program: out-and-back segments of S-curve moves, and the check of a
trajectory against safety limits. Pure numpy, SI units (rad, rad/s, rad/s², rad/s³, s, Hz).

The program (docs/method.md, "Test program") is built by :func:`build_program`: rest, then for
each segment a move out, a dwell, the move back and a dwell, then rest. Every segment returns
the axis to the start position exactly.

Example::

    limits = MoveLimits(velocity_rad_s=50.0, acceleration_rad_s2=1000.0, jerk_rad_s3=50000.0)
    program = build_program([Segment(10 * math.pi, limits)], fs_hz=2500.0,
                            dwell_s=0.05, rest_s=0.1)
    problems = check_within(program, safety_limits, travel_rad=400.0)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .scurve import MoveLimits, plan_move, require_non_negative, require_positive
from .trajectory import Trajectory, concatenate, hold, sample_move

#: relative tolerance of :func:`check_within` (a value may exceed its limit by this fraction)
LIMIT_RTOL = 1e-9


@dataclass(frozen=True)
class Segment:
    """One out-and-back segment of the test program.

    Attributes
    ----------
    distance_rad : float
        Signed length of the move out in rad; the move back is its negative.
    limits : MoveLimits
        Limits of both moves.
    """

    distance_rad: float
    limits: MoveLimits

    def __post_init__(self) -> None:
        if not math.isfinite(self.distance_rad):
            raise ValueError(f"distance_rad (={self.distance_rad!r}) must be finite")


def build_program(
    segments: Sequence[Segment], fs_hz: float, dwell_s: float, rest_s: float
) -> Trajectory:
    """The identification test program, sampled at ``fs_hz``.

    Layout: ``rest_s`` standstill, then for each segment the move out (``+distance_rad``),
    ``dwell_s``, the move back (``-distance_rad``), ``dwell_s``; then ``rest_s``. Standstill
    times are rounded up to whole samples. The position returns exactly to 0 after every
    segment, and each move back is the exact mirror of its move out
    (``back(t) = distance - out(t)``).

    Parameters
    ----------
    segments : sequence of Segment
        At least one.
    fs_hz : float
        Sample rate in Hz.
    dwell_s, rest_s : float
        Standstill after each move and at either end, in s (>= 0).

    Returns
    -------
    Trajectory
        Starts and ends at 0 rad, at rest; ``plans`` holds the moves in order.
    """
    if not segments:
        raise ValueError("build_program needs at least one segment")
    require_positive("fs_hz", fs_hz)
    require_non_negative("dwell_s", dwell_s)
    require_non_negative("rest_s", rest_s)
    rest = hold(fs_hz, rest_s)
    dwell = hold(fs_hz, dwell_s)
    parts: list[Trajectory] = [rest]
    for seg in segments:
        out_plan = plan_move(seg.distance_rad, seg.limits)
        out = sample_move(out_plan, fs_hz)
        back_plan = plan_move(-seg.distance_rad, seg.limits)
        back = sample_move(back_plan, fs_hz)
        parts += [out, dwell, back, dwell]
    parts.append(rest)
    return concatenate(parts)


def peak_excursion_rad(traj: Trajectory) -> float:
    """Largest |position - start position| of a trajectory, in rad."""
    return float(np.max(np.abs(traj.position_rad - traj.position_rad[0])))


def check_within(traj: Trajectory, limits: MoveLimits, travel_rad: float) -> list[str]:
    """Check a trajectory against safety limits.

    Checks the largest excursion from the start (:func:`peak_excursion_rad`) against
    ``travel_rad`` (rad), the sampled and the analytic peak speed, acceleration and jerk against
    ``limits``. The analytic peaks come from ``traj.plans``; the sampled jerk is the largest
    difference quotient of the acceleration (a lower bound of the true jerk). A value passes if
    it is at most ``limit * (1 + 1e-9)``.

    Returns
    -------
    list of str
        Human-readable violations, empty if there are none.
    """
    require_positive("travel_rad", travel_rad)
    problems: list[str] = []

    def over(value: float, limit: float) -> bool:
        return value > limit * (1.0 + LIMIT_RTOL)

    excursion = peak_excursion_rad(traj)
    if over(excursion, travel_rad):
        problems.append(f"excursion {excursion:.6g} rad exceeds the travel {travel_rad:.6g} rad")

    v_max = float(np.max(np.abs(traj.velocity_rad_s)))
    a_max = float(np.max(np.abs(traj.acceleration_rad_s2)))
    if len(traj) > 1:
        j_max = float(np.max(np.abs(np.diff(traj.acceleration_rad_s2)))) * traj.fs_hz
    else:
        j_max = 0.0
    for plan in traj.plans:
        v_max = max(v_max, plan.v_peak_rad_s)
        a_max = max(a_max, plan.a_peak_rad_s2)
        j_max = max(j_max, plan.jerk_rad_s3)

    if over(v_max, limits.velocity_rad_s):
        problems.append(
            f"speed {v_max:.6g} rad/s exceeds the limit {limits.velocity_rad_s:.6g} rad/s"
        )
    if over(a_max, limits.acceleration_rad_s2):
        problems.append(
            f"acceleration {a_max:.6g} rad/s² exceeds the limit"
            f" {limits.acceleration_rad_s2:.6g} rad/s²"
        )
    if over(j_max, limits.jerk_rad_s3):
        problems.append(
            f"jerk {j_max:.6g} rad/s³ exceeds the limit {limits.jerk_rad_s3:.6g} rad/s³"
        )
    return problems
