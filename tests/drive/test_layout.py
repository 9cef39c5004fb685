"""The recorder's layout: the position error of a move sized by the peak it is expected to reach
(issue 16), REAL32 without one and on a recorder without packing; a clipped error found before
it is decoded; a standstill left to the drive."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from canfftune.bus.network import network
from canfftune.bus.simulated import simulated_bus
from canfftune.config.objects import RecorderChannel
from canfftune.config.profile import load_profile
from canfftune.drive.drive import Drive
from canfftune.drive.layout import (
    RANGE_MARGIN,
    REAL32,
    ChannelFormat,
    channel_range,
    plan_layout,
)
from canfftune.errors import DriveError
from canfftune.motion.path import Move, QuietReporter
from canfftune.motion.table import TAIL_KEEP, TablePath, trim
from canfftune.planning.program import Segment, build_program
from canfftune.planning.scurve import MoveLimits
from canfftune.planning.trajectory import Trajectory
from tests.cli.guest_helpers import fast_profile

PAPER = load_profile("profiles/paper-axis.toml")  # packed, int16/int24/int32/real32, 24 bits
VALIDATION: tuple[RecorderChannel, ...] = ("position_error",)


def error_format(peak_counts: float | None, profile=PAPER) -> ChannelFormat:
    layout = plan_layout(profile, VALIDATION, error_counts=peak_counts)
    return layout.formats[layout.channels.index("position_error")]


def test_the_error_range_is_the_expected_peak_with_the_margin():
    assert channel_range(PAPER, "position_error") is None
    assert channel_range(PAPER, "position_error", error_counts=3000.0) == RANGE_MARGIN * 3000.0
    assert channel_range(PAPER, "position_error", error_counts=-3000.0) == RANGE_MARGIN * 3000.0
    assert channel_range(PAPER, "position_error", error_counts=0.01) == RANGE_MARGIN  # >= 1 count
    assert channel_range(PAPER, "position_error", error_counts=float("inf")) is None


@pytest.mark.parametrize(
    ("peak_counts", "fraction_bits"),
    [
        (3000.0, 11),  # without feedforward: ±3750 counts in int24, LSB 2^-11 count
        (6.8, 19),  # with feedforward: ±8.5 counts, LSB 2^-19 count
        (0.5, 22),  # below a count: the range of one count and a bit
        (1e6, 2),  # a window-sized peak: still int24, coarser
    ],
)
def test_each_move_gets_the_int24_binary_point_its_own_peak_allows(peak_counts, fraction_bits):
    f = error_format(peak_counts)
    assert f == ChannelFormat("int24", fraction_bits)
    top = (2**23 - 1) * 2.0**-fraction_bits
    assert top >= RANGE_MARGIN * max(peak_counts, 1.0) > top / 2  # holds it, no bit wasted


def test_the_error_stays_real32_without_a_peak_or_packing_and_the_rest_as_before():
    assert error_format(None) == REAL32
    fixed = dataclasses.replace(
        PAPER, recorder=dataclasses.replace(PAPER.recorder, packing="fixed")
    )
    assert error_format(3000.0, fixed) == REAL32  # a drive that cannot pack: today's layout
    channels = ("position_error", "velocity_actual", "current_command", "current_actual")
    sized, plain = (plan_layout(PAPER, channels, error_counts=e) for e in (3000.0, None))
    assert sized.channels == plain.channels
    assert sized.formats[:3] == plain.formats[:3]  # velocity and currents as they were
    assert (sized.sample_bytes, plain.sample_bytes) == (12, 13)


def test_a_clipped_error_is_found_before_decoding():
    layout = plan_layout(PAPER, ("position_error", "current_actual"), error_counts=100.0)
    f = layout.formats[layout.channels.index("position_error")]
    codes = np.array([0, 5, 2**23 - 1], dtype=np.int64)  # the last at the end of int24
    err = np.stack([(codes >> (8 * k)) & 0xFF for k in range(3)], axis=1).astype(np.uint8)
    cur = np.zeros((3, 3), dtype=np.uint8)
    order = [err if c == "position_error" else cur for c in layout.channels]
    data = np.concatenate(order, axis=1).tobytes()
    assert layout.clipped(data) == ("position_error",)
    assert layout.clipped(data[: 2 * layout.sample_bytes]) == ()
    with pytest.raises(DriveError, match="position_error reached the end of its int24 range"):
        layout.decode(data, 3)
    assert f.kind == "int24"


def test_a_standstill_is_left_to_the_drive_where_the_recorder_records_on():
    zeros = np.zeros(750)
    move = Move(Trajectory(2500.0, zeros, zeros, zeros), ("current_actual",), "hold")
    cut = trim(move, zeros, after_end=True)
    assert (cut.start, cut.stop, cut.tail) == (0, 1 + TAIL_KEEP, 750 - 1 - TAIL_KEEP)
    assert trim(move, zeros, after_end=False).stop == 750  # else played whole


class Steps(QuietReporter):
    def __init__(self) -> None:
        self.lines: list[str] = []

    def step(self, text: str) -> None:
        self.lines.append(text)


def test_a_move_whose_error_left_its_range_is_run_again_with_the_error_in_full(tmp_path):
    profile = fast_profile(tmp_path)
    prof = load_profile(profile)
    traj = build_program(
        [Segment(0.5, MoveLimits(20.0, 400.0, 2e4))], prof.scaling.fs_hz, 0.02, 0.02
    )
    with simulated_bus([(profile, None)]) as sim, network(sim.config) as net:
        drive = Drive(net, prof, clock=sim.clock)
        path, ui = TablePath(drive, clock=sim.clock), Steps()
        move = Move(traj, ("position_demand", "position_actual"), "small move", True)
        rec = path.play(dataclasses.replace(move, error_rad=1e-6), ui)  # 1.25 counts: clipped
        drive.disable()
    again = [s for s in ui.lines if "running it again" in s]
    assert len(again) == 1 and "small move" in again[0]
    err = rec.channels["position_demand"] - rec.channels["position_actual"]
    assert np.max(np.abs(err)) > 10 * RANGE_MARGIN  # recorded in full the second time
    assert rec.channels["position_error"].size == len(traj)


@pytest.mark.parametrize(
    ("peak_counts", "fmt"),
    [
        (3000.0, ChannelFormat("int16", 3)),  # ±3750 counts: int16, LSB 1/8 count
        (6000.0, ChannelFormat("int16", 2)),  # ±7500: LSB 1/4 count, as coarse as allowed
        (12000.0, ChannelFormat("int24", 9)),  # int16 would be 1/2 count: int24 instead
        (0.5, ChannelFormat("int16", 14)),  # a small error still fits int16, finer than asked
    ],
)
def test_an_error_needed_to_a_quarter_count_takes_the_narrowest_format_that_resolves_it(
    peak_counts, fmt
):
    layout = plan_layout(PAPER, VALIDATION, error_counts=peak_counts, error_lsb_counts=0.25)
    assert layout.formats == (fmt,)
    assert error_format(peak_counts).kind == "int24"  # relative to its range: as before
