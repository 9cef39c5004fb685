"""Sampled trajectories: a plan sampled at a rate, standstill, and trajectories joined end to
start. Pure numpy, SI units (rad, rad/s, rad/s², s, Hz)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .scurve import FloatArray, SCurvePlan, require_non_negative, require_positive

#: a product ``duration_s * fs_hz`` within this many samples below an integer counts as that
#: integer, so that rounding in the duration does not add a sample
_SAMPLE_SLACK = 1e-9


def _n_intervals(duration_s: float, fs_hz: float) -> int:
    """Number of sample intervals that cover ``duration_s`` at ``fs_hz`` (at least 0)."""
    return max(0, math.ceil(duration_s * fs_hz - _SAMPLE_SLACK))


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
        require_positive("fs_hz", self.fs_hz)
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
    require_positive("fs_hz", fs_hz)
    n = _n_intervals(plan.duration_s, fs_hz)
    t = np.arange(n + 1, dtype=np.float64) / fs_hz
    pos, vel, acc, _ = plan.sample(t)
    pos[-1] = plan.distance_rad
    vel[-1] = 0.0
    acc[-1] = 0.0
    return Trajectory(fs_hz, pos, vel, acc, plans=(plan,))


def hold(fs_hz: float, duration_s: float, position_rad: float = 0.0) -> Trajectory:
    """Standstill at ``position_rad`` (rad) for ``duration_s`` (s, rounded up to whole samples)."""
    require_positive("fs_hz", fs_hz)
    require_non_negative("duration_s", duration_s)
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
