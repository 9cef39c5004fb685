"""The probe move: a small, slow out-and-back S-curve run before the test program, and the
scaling of a program's moves so that they fit what the probe measured. Pure arithmetic, SI
units (rad, rad/s, rad/s², rad/s³, s, Hz).

The probe stays within a share of every limit (:data:`TRAVEL_SHARE` of the travel,
:data:`MOTION_SHARE` of the speed and acceleration) and keeps its jerk phases at
:data:`JERK_PHASE_S`, so it is gentle enough to run on an axis nothing is known about yet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .design import MoveSpec
from .program import Segment, build_program
from .scurve import MoveLimits
from .trajectory import Trajectory

#: largest share of the travel limit the probe moves out
TRAVEL_SHARE = 0.1
#: largest share of the speed and acceleration limits the probe reaches
MOTION_SHARE = 0.2
#: length of the probe's jerk phases [s] (no shorter than the limit allows)
JERK_PHASE_S = 0.02
#: constant-speed time wanted in each of the probe's moves [s] (friction at speed)
CRUISE_S = 0.04
#: constant-speed samples wanted at the capture rate in each move (the fit needs a cruise)
MIN_CRUISE_SAMPLES = 100
#: standstill before, between and after the probe's two moves [s]
PROBE_REST_S = 0.03
#: the probe moves at most the following-error window over this: a position loop that lags
#: behind its demand falls back at most the distance moved, so the probe cannot reach the window
LAG_MARGIN = 1.5
#: a probe shorter than this [s] goes out and back again (at most MAX_REPEAT times): the fit
#: needs samples
MIN_PROBE_S = 0.6
MAX_REPEAT = 4


@dataclass(frozen=True)
class Probe:
    """The probe move as planned: its move out (the move back is its mirror) and the
    trajectory to play (rest, out, dwell, back, rest)."""

    move: MoveSpec
    traj: Trajectory

    def describe(self) -> str:
        """One line with its figures (printed before it moves)."""
        m = self.move
        return (
            f"probe move: {m.distance_rad:.3g} rad out and back at {m.velocity_rad_s:.3g} rad/s, "
            f"{m.acceleration_rad_s2:.3g} rad/s², {m.jerk_rad_s3:.3g} rad/s³, "
            f"{self.traj.duration_s:.2f} s"
        )


def plan_probe(
    travel_rad: float,
    limits: MoveLimits,
    fs_hz: float,
    capture_hz: float | None = None,
    window_rad: float | None = None,
) -> Probe:
    """The probe for an axis with a travel limit ``travel_rad`` [rad] and the motion
    ``limits``, sampled at ``fs_hz`` [Hz]: speed and acceleration at :data:`MOTION_SHARE` of
    the limits, jerk phases of :data:`JERK_PHASE_S` (or the jerk limit's share), at speed for
    :data:`CRUISE_S` or :data:`MIN_CRUISE_SAMPLES` at the capture rate ``capture_hz`` [Hz]
    (None: ``fs_hz``) if that is longer, never further than :data:`TRAVEL_SHARE` of the
    travel, nor than the following-error window ``window_rad`` [rad] over :data:`LAG_MARGIN`;
    out and back again while it lasts less than :data:`MIN_PROBE_S`."""
    v = MOTION_SHARE * limits.velocity_rad_s
    a = MOTION_SHARE * limits.acceleration_rad_s2
    j = min(MOTION_SHARE * limits.jerk_rad_s3, a / JERK_PHASE_S)
    cruise_s = max(CRUISE_S, MIN_CRUISE_SAMPLES / (capture_hz or fs_hz))
    cap = TRAVEL_SHARE * travel_rad
    if window_rad is not None:
        cap = min(cap, window_rad / LAG_MARGIN)
    distance = min(_reach(v, a, j, cruise_s), cap)
    spec = MoveSpec(distance, v, a, j)
    seg = Segment(distance, MoveLimits(v, a, j))
    traj = build_program([seg], fs_hz, PROBE_REST_S, PROBE_REST_S)
    repeat = min(MAX_REPEAT, math.ceil(MIN_PROBE_S / traj.duration_s))
    if repeat > 1:  # a short probe (a small window) goes out and back again, for the fit
        traj = build_program([seg] * repeat, fs_hz, PROBE_REST_S, PROBE_REST_S)
    return Probe(spec, traj)


def _reach(v: float, a: float, j: float, cruise_s: float) -> float:
    """Distance [rad] of a rest-to-rest move to speed ``v`` with ``a``, ``j`` that cruises for
    ``cruise_s`` [s]."""
    ramp_s = v / a + a / j if v / a >= a / j else 2.0 * math.sqrt(v / j)
    return v * (ramp_s + cruise_s)


def scaled_move(m: MoveSpec, accel_share: float, velocity_share: float) -> MoveSpec:
    """``m`` with its acceleration (and jerk, so the jerk phases keep their length) times
    ``accel_share`` and its speed times ``velocity_share`` (shares in (0, 1])."""
    return MoveSpec(
        m.distance_rad,
        m.velocity_rad_s * velocity_share,
        m.acceleration_rad_s2 * accel_share,
        m.jerk_rad_s3 * accel_share,
    )
