"""The CSP path against the free-running simulated CiA 402 drive: standard objects written as CiA
301 says, SYNC on deadlines, samples attributed by count, late setpoints marked, refusals before
anything is written, every setting given back."""

from __future__ import annotations

import numpy as np
import pytest

from canfftune.drive.settings import read_settings
from canfftune.errors import DriveError, ProfileError, SafetyLimitError
from canfftune.motion.csp.path import CspPath
from canfftune.motion.path import Move
from canfftune.planning.program import Segment, build_program
from canfftune.planning.scurve import MoveLimits
from canfftune.planning.trajectory import concatenate, hold
from canfftune_sim.hosttiming import HostTiming, Latency
from canfftune_sim.options import DriveOptions

from .harness import STANDARD_PROFILE, Quiet, bench, profile

CHANNELS = ("position_demand", "position_actual", "current_actual")
#: a short out-and-back move at 2500 Hz (the trajectory's own rate)
MOVE = concatenate(
    [
        hold(2500.0, 0.1),
        build_program([Segment(20.0, MoveLimits(60.0, 1500.0, 6e4))], 2500.0, 0.05, 0.05),
    ]
)


def _play(b, move=MOVE, fresh=False, ui=None, max_invalid_share=None):
    path = CspPath(b.drive, clock=b.clock)
    path.preflight(None, ui or Quiet())
    rec = path.play(
        Move(move, CHANNELS, "move", fresh=fresh, max_invalid_share=max_invalid_share),
        ui or Quiet(),
    )
    b.drive.disable()
    return path, rec


def test_pdos_written_with_standard_objects_and_no_rpdo_bit_30():
    with bench(profile(STANDARD_PROFILE)) as b:
        path, rec = _play(b)
        pdos = b.sim.pdos
        assert pdos.rpdo[0].can_id == 0x201 and pdos.rpdo[0].valid
        assert [m[0] for m in pdos.tpdo[0].mapped()] == [0x6064, 0x60F4]
        assert [m[0] for m in pdos.tpdo[1].mapped()] == [0x6041, 0x6077]
        assert not any(p.valid for p in (*pdos.rpdo[1:], *pdos.tpdo[2:]))
        assert b.sim.cycles_per_sync == pytest.approx(5.0)  # 2 ms at 2500 Hz: 0x60C2 / 0x1006
        assert int(b.drive.read_u32(0x1400, 1, "rpdo1 cob")) & 0x40000000 == 0
        st = path.runs[-1]
        assert st.tracking_source.startswith("0x60F4") and st.own_frames
        assert st.late_setpoints == 0 and st.invalid == 0
    assert rec.fs_hz == 500.0 and rec.valid is not None and rec.valid.all()


def test_the_recording_follows_the_move_and_the_drive_saw_its_own_demand():
    with bench(profile(STANDARD_PROFILE)) as b:
        p0 = int(b.drive.read("position_actual"))
        _, rec = _play(b)
        target = float(b.sim.target)
    demand, actual = rec.channels["position_demand"], rec.channels["position_actual"]
    counts = MOVE.position_rad * 10000 / (2 * np.pi)
    assert np.max(demand) - p0 == pytest.approx(np.max(counts), abs=2)
    assert demand[-1] == target == p0  # out and back: the drive's demand ends where it began
    # without feedforward the paper axis' slow PID trails by a few thousand counts
    assert 500 < np.max(np.abs(demand - actual)) < 0.1 * np.max(counts)
    # the current is torque actual (per mille of 0x6076) through Kt, in current counts
    assert np.max(np.abs(rec.channels["current_actual"])) > 500


def test_every_setting_the_run_wrote_is_given_back():
    with bench(profile(STANDARD_PROFILE)) as b:
        path = CspPath(b.drive, clock=b.clock)
        before = read_settings(b.drive, path.settings())
        assert any(s.name == "tpdo1.entry1" for s in before)
        path.preflight(None, Quiet())
        path.play(Move(MOVE, CHANNELS, "move"), Quiet())
        b.drive.disable()
        changed = [s for s in read_settings(b.drive, path.settings()) if s not in before]
        assert changed  # the run did change them
        assert path.restore(before) == []
        assert read_settings(b.drive, path.settings()) == before
        assert b.sim.node.nmt.state == "PRE-OPERATIONAL"


def test_a_drive_without_mode_8_is_refused_before_anything_is_written():
    with bench(profile(STANDARD_PROFILE), options=DriveOptions(supports_csp=False)) as b:
        path = CspPath(b.drive, clock=b.clock)
        with pytest.raises(DriveError, match="does not support cyclic synchronous position"):
            path.preflight(None, Quiet())
        assert not [r for r in b.sim.requests if r[0] == "write"]


def test_lockstep_pacing_only_against_a_drive_that_declares_it():
    prof = profile(STANDARD_PROFILE, pacing="lockstep")
    with bench(prof, lockstep=False) as b:
        with pytest.raises(ProfileError, match="runs on its own clock"):
            CspPath(b.drive, clock=b.clock).preflight(None, Quiet())
    with bench(prof, lockstep=True) as b:
        path, rec = _play(b)
        assert rec.valid is not None and rec.valid.all()


def test_the_bus_budget_refuses_a_stream_the_bus_cannot_carry():
    with bench(profile(STANDARD_PROFILE, cycle_hz=2500.0)) as b:
        path = CspPath(b.drive, clock=b.clock)
        with pytest.raises(SafetyLimitError, match="highest cycle rate that fits is 1250 Hz"):
            path.preflight(1_000_000, Quiet())
        with pytest.raises(SafetyLimitError, match="of the 500000 bit/s bus"):
            CspPath(b.drive, clock=b.clock).preflight(500_000, Quiet())
        assert not [r for r in b.sim.requests if r[0] == "write"]


def test_frames_lost_in_the_drive_refuse_the_run_instead_of_guessing():
    with bench(profile(STANDARD_PROFILE), options=DriveOptions(tpdo_loss=0.002)) as b:
        with pytest.raises(DriveError, match="answered .* of the run's .* SYNCs"):
            _play(b)


def test_late_setpoints_are_marked_invalid_and_a_validation_is_repeated():
    late = HostTiming(4, wake=Latency(20e-6, 0.3, ((0.01, 2.1e-3, 3.0e-3),)))
    ui = Quiet()
    with bench(profile(STANDARD_PROFILE), timing=late) as b:
        path, rec = _play(b, fresh=True, ui=ui)
    st = path.runs[-1]
    assert st.late_setpoints > 0 and st.invalid >= st.late_setpoints
    assert rec.valid is not None and int((rec.valid == 0).sum()) == st.invalid
    assert any("repeating the move" in s for s in ui.steps)


def test_a_run_with_too_many_invalid_samples_is_played_again_and_the_best_kept():
    """A move that states the share of invalid samples it can use (the test program) is
    played again while more are invalid, up to ``csp.validation_attempts``, and the run with
    the fewest is returned."""
    late = HostTiming(4, wake=Latency(20e-6, 0.3, ((0.01, 2.1e-3, 3.0e-3),)))
    ui = Quiet()
    with bench(profile(STANDARD_PROFILE), timing=late) as b:
        path, rec = _play(b, ui=ui, max_invalid_share=0.001)
    again = [s for s in ui.steps if "an identification trusts; repeating the move" in s]
    assert again and len(path.runs) == 1
    assert int((rec.valid == 0).sum()) == path.runs[0].invalid
    ui = Quiet()
    with bench(profile(STANDARD_PROFILE), timing=late) as b:
        _play(b, ui=ui, max_invalid_share=0.5)
    assert not [s for s in ui.steps if "repeating the move" in s]


def test_the_drives_position_scaling_and_polarity_are_checked():
    with bench(profile(STANDARD_PROFILE), options=DriveOptions(position_units_per_rev=4096)) as b:
        with pytest.raises(DriveError, match="counts 4096 position units per revolution"):
            CspPath(b.drive, clock=b.clock).preflight(None, Quiet())
    with bench(profile(STANDARD_PROFILE), options=DriveOptions(polarity=0x80)) as b:
        with pytest.raises(DriveError, match="inverts position/velocity"):
            CspPath(b.drive, clock=b.clock).preflight(None, Quiet())


def test_current_actual_in_per_mille_of_the_rated_current():
    prof = profile(STANDARD_PROFILE, current_source="current_actual")
    with bench(prof) as b:
        _, rec = _play(b)
    # 0x6078 (per mille of 0x6075 = 10 A) back in current counts: the paper axis' ~12 A peak
    peak_a = np.max(np.abs(rec.channels["current_actual"])) / 1000.0
    assert 1.0 < peak_a < 30.0


def test_a_fault_during_the_stream_stops_it():
    with bench(profile(STANDARD_PROFILE)) as b:
        b.sim.axis.following_error_counts = 20.0
        with pytest.raises(DriveError, match="left Operation Enabled"):
            _play(b)


def test_torque_offsets_are_streamed_from_the_upstream_gains():
    with bench(profile(STANDARD_PROFILE)) as b:
        path = CspPath(b.drive, clock=b.clock)
        path.preflight(None, Quiet())
        path.play(Move(MOVE, CHANNELS, "move"), Quiet())
        b.drive.disable()
        assert b.sim.torque_offset == 0  # no gains: no offsets
        path.gains.write({"kaff": 0.0, "kb": 0.0, "kfff": 0.0, "kc": 2.0})  # 2 A = 1 N·m
        assert b.sim.gains()["kc"] == 0.0  # kept upstream, not in the drive
        path.play(Move(MOVE, CHANNELS, "move"), Quiet())
        b.drive.disable()
        assert b.sim.torque_offset == 200  # 1 N·m of the 5 N·m rated torque
        assert path.rated_torque_nm == pytest.approx(5.0)


@pytest.mark.parametrize("timing", ["ideal", "measured"])  # measured: the host's late wake-ups
def test_a_crossed_live_limit_quick_stops_the_axis_before_disabling(timing):
    from canfftune.motion.path import Guard

    with bench(profile(STANDARD_PROFILE), timing=timing, seed=3) as b:
        path = CspPath(b.drive, clock=b.clock)
        path.preflight(None, Quiet())
        guard = Guard(following_error_rad=0.2)  # the paper axis trails by ~1 rad without FF
        with pytest.raises(SafetyLimitError, match="following error"):
            path.play(Move(MOVE, CHANNELS, "move", guard=guard), Quiet())
        words = [r[3] for r in b.sim.requests if r[:3] == ("value", 0x6040, 0)]
        assert 0x02 in words  # quick stop ...
        assert words.index(0x02) < len(words) - 1  # ... then disabled
        assert b.sim.state.name not in ("OPERATION_ENABLED", "QUICK_STOP_ACTIVE")
