"""What the run's moves record (issue 16): the test program without the current command where
the probe told the current loop precisely, its trace stating that loop; the validation without
feedforward at a quarter count, the one with feedforward relative to its range."""

from __future__ import annotations

import numpy as np

from canfftune.identify.current_loop import CurrentLoop, from_profile, loop_from_metadata
from canfftune.motion.path import Guard
from canfftune.planning.trajectory import Trajectory
from canfftune.workflow.moves import (
    FIT_CHANNELS,
    NO_FF_ERROR_LSB_COUNTS,
    ident_metadata,
    identification_move,
    validation_move,
)

FS = 2500.0
TRAJ = Trajectory(FS, np.zeros(10), np.zeros(10), np.zeros(10))
PRECISE = CurrentLoop(0.0008, 1e-9, 0, 1e-6, FS, "probe")
ROUGH = CurrentLoop(0.00076, 3e-5, 0, 0.02, FS, "probe")  # ±59 us: 0.15 cycle


def test_the_test_program_leaves_the_command_out_only_after_a_precise_probe():
    without = identification_move(TRAJ, PRECISE, Guard())
    assert without.needed == ("position_actual", "current_actual")
    for loop in (ROUGH, None, from_profile(0.0008, FS)):
        assert identification_move(TRAJ, loop, Guard()).needed == FIT_CHANNELS
    assert "current_command" in FIT_CHANNELS


def test_the_test_program_trace_states_the_probe_loop_it_was_identified_with():
    back = loop_from_metadata(ident_metadata(PRECISE), FS)
    assert back is not None and (back.tau_s, back.dead_cycles) == (0.0008, 0)
    assert ident_metadata(ROUGH) == {} and ident_metadata(None) == {}


def test_only_the_validation_without_feedforward_is_recorded_to_a_quarter_count():
    per = 10000 / (2 * np.pi)
    no_ff = validation_move(TRAJ, "v", Guard(), 0.5, per, with_ff=False, full=False)
    assert no_ff.error_lsb_rad == NO_FF_ERROR_LSB_COUNTS / per == 0.25 / per
    assert no_ff.hold_lead_in and no_ff.fresh and no_ff.error_rad == 0.5
    with_ff = validation_move(TRAJ, "v", Guard(), 0.01, per, with_ff=True, full=False)
    assert with_ff.error_lsb_rad is None  # its peak is printed to 4 digits of a count
    full = validation_move(TRAJ, "v", Guard(), None, per, with_ff=False, full=True)
    assert full.error_lsb_rad is None and not full.hold_lead_in  # what a loop is fitted from
    assert "current_command" in full.channels


def test_a_guard_names_a_crossed_following_error_the_same_on_both_paths():
    guard = Guard(following_error_rad=1.13)
    assert guard.following_error_crossed(1.13, "probe move") is None
    assert guard.following_error_crossed(-1.0, "probe move") is None
    line = guard.following_error_crossed(-1.2, "validation move (no FF)")
    assert line == (
        "the following error reached 1.2 rad during the validation move (no FF), above the run's "
        "limit 1.13 rad (below the window: [limits] following_error_rad, 0x6065): stopped"
    )
    assert Guard().following_error_crossed(100.0, "x") is None  # not watched
