"""Jerk-limited (7-phase) S-curve moves: the plan of one rest-to-rest move.

Pure numpy, SI units throughout: angles in rad, velocity in rad/s, acceleration in rad/s²,
jerk in rad/s³, time in s. Positions are relative to the start of the move, positive in the
direction of a positive ``distance_rad``.

A rest-to-rest move with symmetric limits is time-optimal as the classic 7-phase profile::

    phase   1      2       3      4       5      6       7
    jerk   +J      0      -J      0      -J      0      +J
    time   Tj     Ta      Tj     Tv      Tj     Ta      Tj

with ``Tj`` the jerk time, ``Ta`` the constant-acceleration time and ``Tv`` the constant-velocity
time. Short moves reach neither the velocity limit (``Tv = 0``) nor, shorter still, the
acceleration limit (``Ta = 0``); :func:`plan_move` solves those cases in closed form. Sampling a
plan is :mod:`canfftune.planning.trajectory`, the test program :mod:`canfftune.planning.program`.

Example::

    limits = MoveLimits(velocity_rad_s=50.0, acceleration_rad_s2=1000.0, jerk_rad_s3=50000.0)
    plan = plan_move(10 * math.pi, limits)
    pos_rad, vel_rad_s, acc_rad_s2, jerk_rad_s3 = plan.sample([0.0, 0.1, plan.duration_s])
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def require_positive(name: str, value: float) -> None:
    """ValueError unless ``value`` is finite and > 0 (``name`` says which)."""
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} (={value!r}) must be finite and > 0")


def require_non_negative(name: str, value: float) -> None:
    """ValueError unless ``value`` is finite and >= 0 (``name`` says which)."""
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{name} (={value!r}) must be finite and >= 0")


@dataclass(frozen=True)
class MoveLimits:
    """Limits of a move, all magnitudes (apply in both directions).

    Parameters
    ----------
    velocity_rad_s : float
        Largest speed |v| in rad/s.
    acceleration_rad_s2 : float
        Largest |dv/dt| in rad/s².
    jerk_rad_s3 : float
        Largest |d²v/dt²| in rad/s³.

    Raises
    ------
    ValueError
        A limit that is not finite and > 0.
    """

    velocity_rad_s: float
    acceleration_rad_s2: float
    jerk_rad_s3: float

    def __post_init__(self) -> None:
        require_positive("velocity_rad_s", self.velocity_rad_s)
        require_positive("acceleration_rad_s2", self.acceleration_rad_s2)
        require_positive("jerk_rad_s3", self.jerk_rad_s3)


@dataclass(frozen=True)
class SCurvePlan:
    """Phase durations of a rest-to-rest 7-phase jerk-limited move (see the module docstring).

    Attributes
    ----------
    distance_rad : float
        Signed length of the move in rad; the move starts at 0 and ends at ``distance_rad``.
    t_jerk_s : float
        Duration of each of the four jerk phases (1, 3, 5, 7) in s.
    t_acc_s : float
        Duration of each constant-acceleration phase (2, 6) in s.
    t_vel_s : float
        Duration of the constant-velocity phase (4) in s.
    v_peak_rad_s : float
        Speed reached, a magnitude in rad/s (the velocity has the sign of ``distance_rad``).
    a_peak_rad_s2 : float
        Largest acceleration magnitude reached, in rad/s².
    """

    distance_rad: float
    t_jerk_s: float
    t_acc_s: float
    t_vel_s: float
    v_peak_rad_s: float
    a_peak_rad_s2: float

    @property
    def duration_s(self) -> float:
        """Total duration of the move in s: ``4*Tj + 2*Ta + Tv``."""
        return 4.0 * self.t_jerk_s + 2.0 * self.t_acc_s + self.t_vel_s

    @property
    def jerk_rad_s3(self) -> float:
        """Magnitude of the jerk in the jerk phases, rad/s³ (0 for an empty move)."""
        if self.t_jerk_s <= 0.0:
            return 0.0
        return self.a_peak_rad_s2 / self.t_jerk_s

    @property
    def direction(self) -> float:
        """+1.0 for a positive move, -1.0 for a negative one, 0.0 for an empty one."""
        return float(np.sign(self.distance_rad))

    @property
    def phase_starts_s(self) -> FloatArray:
        """The 8 phase boundary times in s, from 0 to :attr:`duration_s`."""
        tj, ta, tv = self.t_jerk_s, self.t_acc_s, self.t_vel_s
        return np.cumsum([0.0, tj, ta, tj, tv, tj, ta, tj])

    def sample(self, t: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Evaluate the analytic profile at arbitrary times.

        Parameters
        ----------
        t : array_like
            Times in s from the start of the move. Before 0 the axis is at rest at 0, after
            :attr:`duration_s` at rest at ``distance_rad``.

        Returns
        -------
        pos, vel, acc, jerk : ndarray
            Position (rad), velocity (rad/s), acceleration (rad/s²) and jerk (rad/s³), each of
            the shape of ``t``, signed in the direction of the move. At a phase boundary the jerk
            is that of the phase that starts there.
        """
        tt = np.asarray(t, dtype=np.float64)
        shape = tt.shape
        tt = tt.reshape(-1)
        pos = np.zeros_like(tt)
        vel = np.zeros_like(tt)
        acc = np.zeros_like(tt)
        jrk = np.zeros_like(tt)
        sgn = self.direction
        if sgn == 0.0 or self.duration_s <= 0.0:
            return pos.reshape(shape), vel.reshape(shape), acc.reshape(shape), jrk.reshape(shape)

        big_d = abs(self.distance_rad)
        tj, ta, tv = self.t_jerk_s, self.t_acc_s, self.t_vel_s
        t3 = 2.0 * tj + ta  # end of the acceleration half
        t4 = t3 + tv  # start of the deceleration half
        total = self.duration_s
        v_p = self.v_peak_rad_s
        p3 = 0.5 * v_p * t3  # position at the end of the acceleration half

        # acceleration half and cruise, forward in time
        m_acc = (tt >= 0.0) & (tt < t3)
        pa, va, aa, ja = self._accel_half(tt[m_acc], 1.0)
        pos[m_acc], vel[m_acc], acc[m_acc], jrk[m_acc] = pa, va, aa, ja

        m_cruise = (tt >= t3) & (tt < t4)
        pos[m_cruise] = p3 + v_p * (tt[m_cruise] - t3)
        vel[m_cruise] = v_p

        # deceleration half: the acceleration half reversed in time,
        # x(t) = D - x_acc(T - t), v(t) = v_acc(T - t), a(t) = -a_acc(T - t), j(t) = j_acc(T - t)
        m_dec = (tt >= t4) & (tt < total)
        pd, vd, ad, jd = self._accel_half(total - tt[m_dec], -1.0)
        pos[m_dec] = big_d - pd
        vel[m_dec], acc[m_dec], jrk[m_dec] = vd, -ad, jd

        pos[tt >= total] = big_d
        return (
            (sgn * pos).reshape(shape),
            (sgn * vel).reshape(shape),
            (sgn * acc).reshape(shape),
            (sgn * jrk).reshape(shape),
        )

    def _accel_half(
        self, tau: FloatArray, edge: float
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Positive acceleration half (phases 1-3) at ``tau`` in [0, 2*Tj + Ta].

        ``edge`` is +1 when evaluated forward in time (a boundary belongs to the later phase)
        and -1 when evaluated on reversed time for the deceleration half.
        """
        tj, ta = self.t_jerk_s, self.t_acc_s
        a_p, v_p = self.a_peak_rad_s2, self.v_peak_rad_s
        big_j = self.jerk_rad_s3
        t1 = tj
        t2 = tj + ta
        t3 = 2.0 * tj + ta
        p3 = 0.5 * v_p * t3
        v1 = 0.5 * a_p * tj
        p1 = a_p * tj * tj / 6.0

        if edge > 0.0:
            ph1 = tau < t1
            ph3 = tau >= t2
        else:  # reversed time: t_rev = T - t, so tau == t1 belongs to phase 1 forward-wise
            ph1 = tau <= t1
            ph3 = (tau > t2) & ~ph1
        ph2 = ~ph1 & ~ph3

        pos = np.empty_like(tau)
        vel = np.empty_like(tau)
        acc = np.empty_like(tau)
        jrk = np.empty_like(tau)

        s = tau[ph1]
        pos[ph1] = big_j * s**3 / 6.0
        vel[ph1] = 0.5 * big_j * s**2
        acc[ph1] = big_j * s
        jrk[ph1] = big_j

        s = tau[ph2] - t1
        pos[ph2] = p1 + v1 * s + 0.5 * a_p * s**2
        vel[ph2] = v1 + a_p * s
        acc[ph2] = a_p
        jrk[ph2] = 0.0

        r = t3 - tau[ph3]  # time left to the end of the acceleration half
        pos[ph3] = p3 - v_p * r + big_j * r**3 / 6.0
        vel[ph3] = v_p - 0.5 * big_j * r**2
        acc[ph3] = big_j * r
        jrk[ph3] = -big_j
        return pos, vel, acc, jrk


def _phase_times(
    big_d: float, v: float, a: float, j: float
) -> tuple[float, float, float, float, float]:
    """``Tj, Ta, Tv`` [s], the peak speed [rad/s] and acceleration [rad/s²] of a move of
    length ``big_d`` [rad] > 0 under the limits ``v, a, j`` (see :func:`plan_move`)."""
    # the acceleration phase that reaches v
    if v * j >= a * a:
        tj = a / j
        ta = max(0.0, v / a - tj)
        a_p = a
    else:
        tj = math.sqrt(v / j)
        ta = 0.0
        a_p = min(a, j * tj)
    d_v = v * (2.0 * tj + ta)  # distance to accelerate to v and brake back to rest
    if big_d >= d_v:
        return tj, ta, (big_d - d_v) / v, v, a_p
    if big_d >= 2.0 * a**3 / (j * j):
        # v not reached, a reached: v_p² + v_p*a²/j - D*a = 0 (stable form of the root)
        b = a * a / j
        v_p = 2.0 * big_d * a / (b + math.sqrt(b * b + 4.0 * big_d * a))
        tj = a / j
        return tj, max(0.0, v_p / a - tj), 0.0, v_p, a
    # neither reached: D = 2*j*Tj³
    tj = (big_d / (2.0 * j)) ** (1.0 / 3.0)
    a_p = min(a, j * tj)
    return tj, 0.0, 0.0, a_p * tj, a_p


def plan_move(distance_rad: float, limits: MoveLimits) -> SCurvePlan:
    """Time-optimal rest-to-rest jerk-limited move.

    Parameters
    ----------
    distance_rad : float
        Signed length of the move in rad (0 gives an empty move of zero duration).
    limits : MoveLimits
        Velocity (rad/s), acceleration (rad/s²) and jerk (rad/s³) limits.

    Returns
    -------
    SCurvePlan
        The phase durations. The reached speed, acceleration and jerk never exceed the limits.

    Notes
    -----
    With ``v, a, j`` the limits and ``D = |distance_rad|``:

    * the acceleration limit is reached on the way to ``v`` if ``v*j >= a²``; reaching ``v``
      then needs ``Tj = a/j, Ta = v/a - a/j``, otherwise ``Tj = sqrt(v/j), Ta = 0``;
    * ``v`` is reached if ``D >= v*(2*Tj + Ta)``; the remainder is cruised, ``Tv = (D - ...)/v``;
    * otherwise, if ``D >= 2*a³/j²`` the acceleration limit is still reached and the peak speed
      solves ``v_p² + v_p*a²/j - D*a = 0``;
    * otherwise neither is reached: ``Tj = (D/(2*j))^(1/3)``, ``Ta = 0``.
    """
    if not math.isfinite(distance_rad):
        raise ValueError(f"distance_rad (={distance_rad!r}) must be finite")
    big_d = abs(distance_rad)
    if big_d == 0.0:
        return SCurvePlan(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    a = limits.acceleration_rad_s2
    tj, ta, tv, v_p, a_p = _phase_times(big_d, limits.velocity_rad_s, a, limits.jerk_rad_s3)
    v_p = min(limits.velocity_rad_s, v_p)
    return SCurvePlan(
        distance_rad=float(distance_rad),
        t_jerk_s=float(tj),
        t_acc_s=float(ta),
        t_vel_s=float(tv),
        v_peak_rad_s=float(v_p),
        a_peak_rad_s2=float(min(a, a_p)),
    )
