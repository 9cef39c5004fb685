"""Which logged recording `identify --bus-log` re-identifies: the test program's, also where a
move was recorded again in full (two recordings of one table), with the probe's current loop
where the test program left the command out."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from canfftune.config.profile import load_profile
from canfftune.drive.recording import Recording
from canfftune.errors import TraceError
from canfftune.workflow.offline import LoggedRecording, identification_trace

PAPER = load_profile("profiles/paper-axis.toml")
FS = PAPER.scaling.fs_hz


def logged(channels: tuple[str, ...], table: int, n: int, seed: int) -> LoggedRecording:
    rng = np.random.default_rng(seed)
    cols = {c: rng.normal(0.0, 100.0, n) for c in channels}
    if "position_error" in cols:
        cols["position_actual"] = np.cumsum(rng.normal(0.0, 5.0, n))
    return LoggedRecording(0.0, channels, Recording(FS, cols), table)


def test_the_test_program_is_the_second_table_recorded_with_current_and_position():
    found = [
        logged(("velocity_actual", "current_actual"), 1, 40, 0),  # the hold: no position
        logged(("position_error", "current_command", "current_actual"), 2, 50, 1),  # probe
        logged(("position_error", "current_command", "current_actual"), 2, 50, 2),  # again
        logged(("position_error", "current_actual"), 3, 70, 3),  # the test program
        logged(("position_error", "current_actual"), 3, 80, 4),  # ... recorded again in full
        logged(("position_error", "velocity_actual", "current_actual"), 4, 90, 5),  # validation
        logged(("position_error",), 4, 90, 6),  # with feedforward: no current
    ]
    tr = identification_trace(PAPER, Path("log.blf"), found)
    assert tr.t_s.size == 80  # the last recording of the test program's table
    assert tr.get("current_cmd_a") is None


def test_a_log_without_a_test_program_is_named():
    probe = logged(("position_error", "current_command", "current_actual"), 1, 50, 1)
    with pytest.raises(TraceError, match="1 tables recorded with the measured current"):
        identification_trace(PAPER, Path("log.blf"), [probe, probe])
