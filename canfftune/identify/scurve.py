"""Jerk-limited (7-phase) S-curve moves and the identification test program.

Pure numpy, SI units throughout: angles in rad, velocity in rad/s, acceleration in rad/s²,
jerk in rad/s³, time in s, sample rate in Hz. Positions are relative to the start of the move
(or program), positive in the direction of a positive ``distance_rad``.

A rest-to-rest move with symmetric limits is time-optimal as the classic 7-phase profile::

    phase   1      2       3      4       5      6       7
    jerk   +J      0      -J      0      -J      0      +J
    time   Tj     Ta      Tj     Tv      Tj     Ta      Tj

with ``Tj`` the jerk time, ``Ta`` the constant-acceleration time and ``Tv`` the constant-velocity
time. Short moves reach neither the velocity limit (``Tv = 0``) nor, shorter still, the
acceleration limit (``Ta = 0``); :func:`plan_move` solves those cases in closed form.

The identification program (METHOD.md, "Identification") is built by :func:`build_program`:
rest, then for each segment a move out, a dwell, the move back and a dwell, then rest. Every
segment returns the axis to the start position exactly.

Example::

    limits = MoveLimits(velocity_rad_s=50.0, acceleration_rad_s2=1000.0, jerk_rad_s3=50000.0)
    program = build_program([Segment(10 * math.pi, limits)], fs_hz=2500.0,
                            dwell_s=0.05, rest_s=0.1)
    problems = check_within(program, safety_limits, travel_rad=400.0)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

__all__ = [
    "MoveLimits",
    "SCurvePlan",
    "Segment",
    "Trajectory",
    "build_program",
    "check_within",
    "concatenate",
    "hold",
    "peak_excursion_rad",
    "plan_move",
    "sample_move",
]

FloatArray = npt.NDArray[np.float64]

#: relative tolerance of :func:`check_within` (a value may exceed its limit by this fraction)
LIMIT_RTOL = 1e-9

#: a product ``duration_s * fs_hz`` within this many samples below an integer counts as that
#: integer, so that rounding in the duration does not add a sample
_SAMPLE_SLACK = 1e-9


def _check_positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} (={value!r}) must be finite and > 0")


def _check_non_negative(name: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{name} (={value!r}) must be finite and >= 0")


def _n_intervals(duration_s: float, fs_hz: float) -> int:
    """Number of sample intervals that cover ``duration_s`` at ``fs_hz`` (at least 0)."""
    return max(0, math.ceil(duration_s * fs_hz - _SAMPLE_SLACK))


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
        _check_positive("velocity_rad_s", self.velocity_rad_s)
        _check_positive("acceleration_rad_s2", self.acceleration_rad_s2)
        _check_positive("jerk_rad_s3", self.jerk_rad_s3)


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
    v = limits.velocity_rad_s
    a = limits.acceleration_rad_s2
    j = limits.jerk_rad_s3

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
        v_p = v
        tv = (big_d - d_v) / v
    elif big_d >= 2.0 * a**3 / (j * j):
        # v not reached, a reached: v_p² + v_p*a²/j - D*a = 0 (stable form of the root)
        b = a * a / j
        v_p = 2.0 * big_d * a / (b + math.sqrt(b * b + 4.0 * big_d * a))
        tj = a / j
        ta = max(0.0, v_p / a - tj)
        a_p = a
        tv = 0.0
    else:
        # neither reached: D = 2*j*Tj³
        tj = (big_d / (2.0 * j)) ** (1.0 / 3.0)
        ta = 0.0
        a_p = min(a, j * tj)
        tv = 0.0
        v_p = a_p * tj
    v_p = min(v, v_p)
    return SCurvePlan(
        distance_rad=float(distance_rad),
        t_jerk_s=float(tj),
        t_acc_s=float(ta),
        t_vel_s=float(tv),
        v_peak_rad_s=float(v_p),
        a_peak_rad_s2=float(min(a, a_p)),
    )


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A sampled trajectory: sample ``k`` is at ``t = k / fs_hz``.

    Attributes
    ----------
    fs_hz : float
        Sample rate in Hz (> 0).
    position_rad, velocity_rad_s, acceleration_rad_s2 : ndarray
        1-D float arrays of equal length (>= 1): position relative to the start in rad,
        velocity in rad/s, acceleration in rad/s². Treat them as read-only.
    plans : tuple of SCurvePlan
        The moves the trajectory was sampled from (empty if unknown); used by
        :func:`check_within` for the analytic peaks and the jerk.
    """

    fs_hz: float
    position_rad: FloatArray
    velocity_rad_s: FloatArray
    acceleration_rad_s2: FloatArray
    plans: tuple[SCurvePlan, ...] = field(default=())

    def __post_init__(self) -> None:
        _check_positive("fs_hz", self.fs_hz)
        arrays = {}
        for name in ("position_rad", "velocity_rad_s", "acceleration_rad_s2"):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.ndim != 1 or arr.size == 0:
                raise ValueError(f"{name} must be a non-empty 1-D array, got shape {arr.shape}")
            arrays[name] = arr
            object.__setattr__(self, name, arr)
        sizes = {name: arr.size for name, arr in arrays.items()}
        if len(set(sizes.values())) != 1:
            raise ValueError(f"arrays must have equal lengths, got {sizes}")
        object.__setattr__(self, "plans", tuple(self.plans))

    def __len__(self) -> int:
        return int(self.position_rad.size)

    @property
    def t_s(self) -> FloatArray:
        """Sample times in s, ``k / fs_hz``."""
        return np.arange(len(self), dtype=np.float64) / self.fs_hz

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample in s, ``(len - 1) / fs_hz``."""
        return (len(self) - 1) / self.fs_hz


def sample_move(plan: SCurvePlan, fs_hz: float) -> Trajectory:
    """Sample a planned move at ``t = k / fs_hz`` for ``k = 0 .. ceil(duration * fs_hz)``.

    The last sample is set exactly to the target (``plan.distance_rad``) at rest, so that moves
    concatenate without drift. (A duration within 1e-9 of a sample below an integer number of
    samples does not get an extra sample.)

    Parameters
    ----------
    plan : SCurvePlan
        The move.
    fs_hz : float
        Sample rate in Hz.
    """
    _check_positive("fs_hz", fs_hz)
    n = _n_intervals(plan.duration_s, fs_hz)
    t = np.arange(n + 1, dtype=np.float64) / fs_hz
    pos, vel, acc, _ = plan.sample(t)
    pos[-1] = plan.distance_rad
    vel[-1] = 0.0
    acc[-1] = 0.0
    return Trajectory(fs_hz, pos, vel, acc, plans=(plan,))


def hold(fs_hz: float, duration_s: float, position_rad: float = 0.0) -> Trajectory:
    """Standstill at ``position_rad`` (rad) for ``duration_s`` (s, rounded up to whole samples)."""
    _check_positive("fs_hz", fs_hz)
    _check_non_negative("duration_s", duration_s)
    n = _n_intervals(duration_s, fs_hz) + 1
    return Trajectory(fs_hz, np.full(n, float(position_rad)), np.zeros(n), np.zeros(n))


def concatenate(trajs: Sequence[Trajectory], *, atol: float = 1e-9) -> Trajectory:
    """Join trajectories end to start; each one's positions are taken relative to its start.

    The first sample of every trajectory after the first is the last sample of the previous
    one (same state), so it is dropped; the result's duration is the sum of the durations.
    The positions of each trajectory are shifted by ``previous end - own start``, so a
    trajectory that starts at 0 continues from where the previous one ended, exactly.

    Parameters
    ----------
    trajs : sequence of Trajectory
        At least one, all at the same ``fs_hz``.
    atol : float
        Allowed mismatch of velocity (rad/s) and acceleration (rad/s²) at each joint.

    Raises
    ------
    ValueError
        No trajectories, different sample rates, or a jump in velocity/acceleration at a joint.
    """
    if not trajs:
        raise ValueError("concatenate needs at least one trajectory")
    fs_hz = trajs[0].fs_hz
    pos_parts = [trajs[0].position_rad]
    vel_parts = [trajs[0].velocity_rad_s]
    acc_parts = [trajs[0].acceleration_rad_s2]
    plans: list[SCurvePlan] = list(trajs[0].plans)
    end_pos = float(trajs[0].position_rad[-1])
    end_vel = float(trajs[0].velocity_rad_s[-1])
    end_acc = float(trajs[0].acceleration_rad_s2[-1])
    for i, tr in enumerate(trajs[1:], start=1):
        if tr.fs_hz != fs_hz:
            raise ValueError(f"trajectory {i}: fs_hz (={tr.fs_hz}) differs from {fs_hz}")
        dv = abs(float(tr.velocity_rad_s[0]) - end_vel)
        da = abs(float(tr.acceleration_rad_s2[0]) - end_acc)
        if dv > atol or da > atol:
            raise ValueError(
                f"trajectory {i} does not continue the previous one: velocity jumps by {dv} rad/s,"
                f" acceleration by {da} rad/s²"
            )
        start = float(tr.position_rad[0])
        pos = tr.position_rad[1:] if start == 0.0 else tr.position_rad[1:] - start
        pos_parts.append(end_pos + pos)
        vel_parts.append(tr.velocity_rad_s[1:])
        acc_parts.append(tr.acceleration_rad_s2[1:])
        plans.extend(tr.plans)
        if len(tr) > 1:
            end_pos = float(pos_parts[-1][-1])
            end_vel = float(tr.velocity_rad_s[-1])
            end_acc = float(tr.acceleration_rad_s2[-1])
    return Trajectory(
        fs_hz,
        np.concatenate(pos_parts),
        np.concatenate(vel_parts),
        np.concatenate(acc_parts),
        plans=tuple(plans),
    )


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
    _check_positive("fs_hz", fs_hz)
    _check_non_negative("dwell_s", dwell_s)
    _check_non_negative("rest_s", rest_s)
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
    _check_positive("travel_rad", travel_rad)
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
