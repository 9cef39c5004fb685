"""A move with torque offsets starts from where the just-enabled axis holds (motion/csp/anchor.py):
the sag under the constant load before the first offset acts is not left to the integrator."""

from __future__ import annotations

import numpy as np
import pytest

from canfftune.motion.csp.anchor import RAMP_S, anchored_targets
from canfftune.motion.csp.path import CspPath
from canfftune.motion.path import Move

from .harness import STANDARD_PROFILE, Quiet, bench, profile
from .test_csp_path import CHANNELS, MOVE


def test_the_targets_step_to_the_held_position_one_count_per_sync_within_the_standstill():
    targets = np.concatenate([np.full(40, 100.0), 100.0 + np.arange(1, 21) ** 2])
    out = anchored_targets(targets, -7, 500.0)
    ramp = int(np.flatnonzero(out == 93.0)[0]) + 1
    assert ramp >= RAMP_S * 500.0  # over at least RAMP_S, from the held target on
    assert out[0] != targets[0] + -7 and np.all(np.abs(np.diff(np.r_[100.0, out[:ramp]])) <= 1)
    np.testing.assert_array_equal(out[ramp:], targets[ramp:] - 7)
    # a shift larger than the ramp's SYNCs takes one SYNC per count
    assert np.all(np.abs(np.diff(anchored_targets(targets, 30, 500.0)[:35])) <= 1)
    # never into the motion: the ramp ends with the standstill
    short = np.concatenate([np.full(3, 0.0), np.arange(1.0, 10.0)])
    np.testing.assert_array_equal(anchored_targets(short, 5, 500.0)[3:], short[3:] + 5)
    np.testing.assert_array_equal(anchored_targets(targets, 0, 500.0), targets)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_move_with_torque_offsets_starts_where_the_axis_holds(seed):
    with bench(profile(STANDARD_PROFILE), timing="measured", seed=seed) as b:
        path = CspPath(b.drive, clock=b.clock)
        path.preflight(None, Quiet())
        path.gains.write({"kaff": 0.0, "kb": 0.0, "kfff": 0.0, "kc": 2.0})  # 2 A = Ma, 1 N·m
        rec = path.play(Move(MOVE, CHANNELS, "move"), Quiet())
        b.drive.disable()
        st = path.runs[-1]
    error = rec.channels["position_demand"] - rec.channels["position_actual"]
    # the leading standstill (0.1 s = 50 SYNCs) after the step to where the axis holds: the
    # axis sagged 5-9 counts before the first offset acted and stuck there in its friction
    assert np.max(np.abs(error[10:45])) <= 1.0
    assert st.late_setpoints_moving == 0  # the step within the standstill is not a late one
