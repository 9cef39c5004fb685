"""The CSP path's model of a drive's own feedforward against a linearly interpolating drive."""

from __future__ import annotations

import math

import numpy as np
import pytest

from canfftune.motion.csp.basis import chord_offset, segment_basis
from canfftune.planning.scurve import MoveLimits, plan_move
from canfftune.planning.trajectory import sample_move
from sim.interp import Interpolator, Latch

COUNTS_PER_REV = 10_000
CYCLE_HZ = 500.0
TICKS = 5  # loop cycles per SYNC period (a 2500 Hz loop)


def _drive_inputs(targets_counts: np.ndarray) -> np.ndarray:
    """What the simulated drive's linear interpolator feeds its own gains over each SYNC
    period (DesAcc, DesVel in counts per tick), row j for the period toward target j."""
    interp = Interpolator("linear", "hold", float(targets_counts[0]), TICKS)
    rows = [(0.0, 0.0)]
    for target in targets_counts[1:]:
        interp.start(Latch(float(target), 0))
        acc, vel = [], []
        for _ in range(TICKS):
            interp.next_demand()
            acc.append(interp.acc)
            vel.append(interp.vel)
        rows.append((float(np.mean(acc)), float(np.mean(vel))))
    return np.asarray(rows)


def test_segment_basis_is_what_a_linear_interpolator_feeds_the_drives_gains() -> None:
    plan = plan_move(20.0, MoveLimits(100.0, 1000.0, 50_000.0))
    traj = sample_move(plan, 2500.0)
    t = np.arange(0.0, traj.duration_s, 1.0 / CYCLE_HZ)
    position = np.interp(t, traj.t_s, traj.position_rad)
    counts = position * COUNTS_PER_REV / (2.0 * math.pi)
    drive = _drive_inputs(counts)
    rad_per_count = 2.0 * math.pi / COUNTS_PER_REV
    tick_hz = CYCLE_HZ * TICKS
    basis = segment_basis(position, CYCLE_HZ)
    np.testing.assert_allclose(basis[:, 0], drive[:, 0] * rad_per_count * tick_hz**2, atol=1e-6)
    np.testing.assert_allclose(basis[:, 1], drive[:, 1] * rad_per_count * tick_hz, atol=1e-9)
    np.testing.assert_array_equal(basis[:, 2], np.sign(drive[:, 1]))
    # the drive's DesAcc lags the trajectory's acceleration: it is not the sampled one
    acc = np.interp(t, traj.t_s, traj.acceleration_rad_s2)
    assert np.max(np.abs(basis[:, 0] - acc)) > 0.1 * np.max(np.abs(acc))


def test_chord_offset_is_how_far_a_linear_interpolators_demand_lies_off_the_curve() -> None:
    """Over each SYNC period the interpolated demand (the chord to the next setpoint) lies,
    on average over the drive's loop ticks, a * T**2 / 12 beside the trajectory through the
    setpoints (5 ticks per period: 0.08 instead of 1/12 of a * T**2)."""
    plan = plan_move(20.0, MoveLimits(100.0, 1000.0, 50_000.0))
    traj = sample_move(plan, CYCLE_HZ * TICKS)
    t = np.arange(0.0, traj.duration_s, 1.0 / CYCLE_HZ)
    position = np.interp(t, traj.t_s, traj.position_rad)
    interp = Interpolator("linear", "hold", float(position[0]), TICKS)
    mean_off = [0.0]
    for j in range(1, t.size):
        interp.start(Latch(float(position[j]), 0))
        ticks = t[j - 1] + np.arange(1, TICKS + 1) / (CYCLE_HZ * TICKS)
        chord = [interp.next_demand() for _ in range(TICKS)]
        mean_off.append(float(np.mean(chord - np.interp(ticks, traj.t_s, traj.position_rad))))
    # the period toward setpoint j is centred half a period before it
    acc = np.interp(t - 0.5 / CYCLE_HZ, traj.t_s, traj.acceleration_rad_s2)
    model = chord_offset(acc, CYCLE_HZ)
    big = np.abs(acc) > 0.9 * np.max(np.abs(acc))
    np.testing.assert_allclose(np.asarray(mean_off)[big], model[big], rtol=0.1)
    assert np.max(np.abs(model)) == pytest.approx(1000.0 / CYCLE_HZ**2 / 12.0)
