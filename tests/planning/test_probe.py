"""The probe move stays within its shares of every limit, is short, and comes back."""

from __future__ import annotations

import math

import numpy as np
import pytest

from canfftune.planning.design import MoveSpec
from canfftune.planning.probe import (
    MOTION_SHARE,
    TRAVEL_SHARE,
    plan_probe,
    scaled_move,
)
from canfftune.planning.program import check_within
from canfftune.planning.scurve import MoveLimits

PAPER = MoveLimits(250.0, 3000.0, 200000.0)


@pytest.mark.parametrize(
    "travel,fs,capture", [(400.0, 2500.0, None), (400.0, 2500.0, 500.0), (20.0, 1000.0, None)]
)
def test_probe_within_its_shares_and_back_to_the_start(travel, fs, capture):
    p = plan_probe(travel, PAPER, fs, capture)
    share = MoveLimits(
        MOTION_SHARE * PAPER.velocity_rad_s,
        MOTION_SHARE * PAPER.acceleration_rad_s2,
        MOTION_SHARE * PAPER.jerk_rad_s3,
    )
    assert check_within(p.traj, share, TRAVEL_SHARE * travel) == []
    assert p.traj.position_rad[-1] == pytest.approx(0.0, abs=1e-9)
    assert float(np.min(p.traj.velocity_rad_s)) < 0 < float(np.max(p.traj.velocity_rad_s))
    assert p.traj.duration_s < 1.0
    assert "probe move" in p.describe() and "rad/s²" in p.describe()


def test_probe_cruises_long_enough_at_a_slow_capture():
    fast, slow = plan_probe(400.0, PAPER, 2500.0), plan_probe(400.0, PAPER, 2500.0, 500.0)
    assert slow.traj.duration_s > fast.traj.duration_s


def test_scaling_keeps_the_jerk_phases():
    m = MoveSpec(10 * math.pi, 200.0, 1000.0, 50000.0)
    s = scaled_move(m, 0.5, 0.8)
    assert s.distance_rad == m.distance_rad
    assert s.velocity_rad_s == pytest.approx(160.0)
    assert s.acceleration_rad_s2 / s.jerk_rad_s3 == pytest.approx(
        m.acceleration_rad_s2 / m.jerk_rad_s3
    )
