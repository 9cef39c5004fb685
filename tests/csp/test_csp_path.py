"""CspPath against the simulated CSP drive: what it records, and missed, late and faulted runs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from canfftune.drive.recording import Recording
from canfftune.errors import DriveError
from canfftune.motion.csp.path import CspPath
from canfftune.motion.path import Move
from canfftune.motion.select import make_path
from canfftune.planning.program import Segment, build_program
from canfftune.planning.scurve import MoveLimits

from .harness import OFFSETS_PROFILE, Quiet, bench, profile

CHANNELS = (
    "position_demand",
    "position_actual",
    "velocity_actual",
    "current_actual",
    "current_command",
)
#: a short out-and-back move (about 0.3 s)
MOVE = build_program([Segment(2 * math.pi, MoveLimits(60.0, 2000.0, 1e5))], 2500.0, 0.02, 0.02)


def _play(b, traj=MOVE, label="move"):
    path = make_path(b.drive, clock=b.clock)
    assert isinstance(path, CspPath)
    rec = path.play(Move(traj, CHANNELS, label), Quiet())
    return path, rec


def _fault_at(cycles, pdo, kind):
    """Drop or delay TPDO ``pdo`` at the given cycles of the first stream only."""
    seen = {"first": None}

    def fault(k, number):
        if seen["first"] is None:
            seen["first"] = k
        return kind if number == pdo and k in cycles else None

    return fault


def test_records_at_the_capture_rate_what_it_sent():
    prof = profile(cycle_hz=500.0)
    with bench(prof) as b:
        path, rec = _play(b)
        st = path.runs[-1]
        assert b.sim.cycles_per_sync == pytest.approx(5.0)
        assert b.sim.pdos.rpdo[0].can_id == 0x201 and b.sim.pdos.tpdo[1].can_id == 0x281
    assert rec.fs_hz == 500.0
    # no current command over CSP; velocity from position actual (velocity_source)
    assert set(rec.channels) == {"position_demand", "position_actual", "current_actual"}
    n = math.ceil(MOVE.duration_s * 500.0 - 1e-9) + 1
    assert rec.channels["position_demand"].size == n
    demand = rec.channels["position_demand"]
    assert np.all(demand == np.rint(demand))  # integer counts, as sent
    counts = np.rint(MOVE.position_rad * 10000 / (2 * math.pi))
    np.testing.assert_array_equal(demand[:-1] - demand[0], counts[: 5 * (n - 1) : 5] - counts[0])
    assert demand[-1] - demand[0] == counts[-1] - counts[0]  # the last one at the end
    err = demand - rec.channels["position_actual"]
    assert np.max(np.abs(err)) < 2000  # it followed (no feedforward: gravity sags it)
    assert (st.cycles, st.missed, st.late, st.interpolated) == (n, 0, 0, 0)
    trace = b.drive.to_trace(rec, {})
    assert trace.fs_hz == pytest.approx(500.0)
    p = trace.get("position_rad")
    assert p is not None
    np.testing.assert_allclose(trace.velocity_rad_s[1:-1], (p[2:] - p[:-2]) * 250.0)


def test_velocity_actual_when_asked_for():
    prof = profile(
        cycle_hz=500.0,
        velocity_source="velocity_actual",
        tpdo=[
            {"number": 1, "objects": ["position_actual", "torque_actual", "sync_echo"]},
            {"number": 2, "objects": ["velocity_actual", "statusword", "sync_echo"]},
        ],
    )
    with bench(prof) as b:
        _, rec = _play(b)
        assert rec.channels["velocity_actual"][-1] == b.sim.axis.velocity_counts_s


def test_wall_clock_pacing_records_the_same_as_lockstep():
    recs = []
    for pacing in ("lockstep", "wall_clock"):
        with bench(profile(cycle_hz=500.0, pacing=pacing)) as b:
            recs.append(_play(b)[1])
    for name in recs[0].channels:
        np.testing.assert_array_equal(recs[0].channels[name], recs[1].channels[name])


def test_missing_tpdos_refused():
    prof = profile(tpdo_timeout_s=0.02)
    with bench(prof, tpdo_fault=_fault_at({300, 301}, 2, "drop")) as b:
        path = make_path(b.drive, clock=b.clock)
        with pytest.raises(DriveError) as err:
            path.play(Move(MOVE, CHANNELS, "move"), Quiet())
    text = str(err.value)
    assert "the move: TPDO2 missing in 2 of" in text and "longest gap 2 cycles" in text
    assert "first at cycle 300" in text and "csp.gap = 'refuse'" in text
    assert path.runs[-1].missed == 2


def test_missing_tpdos_interpolated():
    clean = None
    with bench(profile()) as b:
        clean = _play(b)[1]
    with bench(
        profile(tpdo_timeout_s=0.02, gap="interpolate"), tpdo_fault=_fault_at({300, 301}, 1, "drop")
    ) as b:
        path, rec = _play(b)
    st = path.runs[-1]
    assert (st.missed, st.interpolated, st.longest_gap) == (2, 2, 2)
    for name in ("position_actual", "current_actual"):  # both in TPDO1
        v, v0 = rec.channels[name], clean.channels[name]
        np.testing.assert_allclose(v[300:302], np.interp([300, 301], [299, 302], v0[[299, 302]]))
        keep = np.r_[0:300, 302 : v.size]
        np.testing.assert_array_equal(v[keep], v0[keep])  # the rest is untouched


def test_a_gap_longer_than_allowed_is_refused():
    prof = profile(tpdo_timeout_s=0.02, gap="interpolate", max_gap_cycles=3)
    with bench(prof, tpdo_fault=_fault_at(set(range(200, 205)), 1, "drop")) as b:
        with pytest.raises(DriveError, match=r"longest gap 5 cycles.*max_gap_cycles = 3"):
            _play(b)


def test_late_tpdos_are_counted_and_placed_by_the_sync_counter():
    with bench(profile()) as b:
        clean = _play(b)[1]
    with bench(profile(tpdo_timeout_s=0.02), tpdo_fault=_fault_at({100, 400}, 1, "delay")) as b:
        path, rec = _play(b)
    st = path.runs[-1]
    assert st.late >= 2 and st.missed == 0
    for name in clean.channels:  # the echo put each late frame where it belongs
        np.testing.assert_array_equal(rec.channels[name], clean.channels[name])


def test_without_an_echo_a_late_frame_is_a_missed_cycle():
    tpdo = [
        {"number": 1, "objects": ["position_actual", "velocity_actual"]},
        {"number": 2, "objects": ["statusword", "torque_actual"]},
    ]
    prof = profile(
        tpdo=tpdo, sync_echo=None, sync_counter_overflow=0, tpdo_timeout_s=0.3, gap="interpolate"
    )
    with bench(prof, tpdo_fault=_fault_at({150}, 2, "delay")) as b:
        path, _ = _play(b)
    st = path.runs[-1]
    assert st.missed == 1 and st.late == 1 and st.interpolated == 1


def test_a_fault_during_the_stream_stops_it():
    with bench(profile()) as b:
        b.sim.axis.following_error_counts = 50.0
        with pytest.raises(
            DriveError,
            match=r"drive left Operation Enabled \(FAULT, error code "
            r"0x8611\) during the move",
        ):
            _play(b)


def test_torque_offsets_are_streamed_from_the_upstream_gains():
    with bench(profile(OFFSETS_PROFILE)) as b:
        path = make_path(b.drive, clock=b.clock)
        assert isinstance(path, CspPath) and path.upstream is not None
        assert path.upstream.names == ("kaff", "kb", "kfff", "kc")
        gains = path.gains
        assert gains.read() == {}  # the drive has none, the upstream controller none yet
        path.play(Move(MOVE, CHANNELS, "move"), Quiet())
        assert b.sim.torque_offset == 0  # no gains: no offsets
        gains.write({"kaff": 0.002, "kb": 0.04, "kfff": 1.0, "kc": 2.0})
        assert gains.verify({"kc": 2.0}) == {"kc": 2.0}
        path.play(Move(MOVE, CHANNELS, "move"), Quiet())
        # at rest at the end: Kc = 2 A -> 1 N·m = 200 per mille of the 5 N·m rated torque
        assert b.sim.torque_offset == 200
        assert path.rated_torque_nm == pytest.approx(5.0)


def test_traces_are_timed_at_the_capture_rate():
    with bench(profile(cycle_hz=500.0)) as b:
        tr = b.drive.to_trace(Recording(500.0, {"position_actual": np.arange(10.0)}), {})
        assert tr.fs_hz == pytest.approx(500.0) and tr.metadata["fs_hz"] == "500.0"
    with bench(profile(cycle_hz=1000.0)) as b:
        rec = Recording(
            1000.0, {"position_actual": np.arange(50.0), "velocity_actual": np.full(50, 1000.0)}
        )
        tr = b.drive.to_trace(rec, {})
        assert tr.fs_hz == pytest.approx(1000.0) and tr.metadata["fs_hz"] == "1000.0"
        assert b.drive.units.fs_hz == 2500.0  # the drive's own rate is untouched


def test_a_drive_without_csp_is_refused_before_any_mapping(monkeypatch):
    import canfftune_sim.csp

    monkeypatch.setattr(canfftune_sim.csp, "SUPPORTED_MODES", 1 << 16)
    with bench(profile()) as b:
        with pytest.raises(
            DriveError,
            match=r"node 1 does not support cyclic synchronous "
            r"position \(0x6502 = 0x00010000, bit 7 clear\)",
        ):
            _play(b)
        assert not b.sim.pdos.rpdo[0].valid


def test_sync_cob_id_and_cycle_period_object_are_written():
    prof = profile(
        cycle_hz=500.0,
        sync_cob_id=0x90,
        period_object="communication_cycle_period",
        rpdo=[{"number": 2, "cob_id": 0x333, "objects": ["target_position"]}],
    )
    with bench(prof) as b:
        path, rec = _play(b)
        assert (b.sim.sync_cob_id, b.sim.cycle_period_us, b.sim.sync_overflow) == (0x90, 2000, 240)
        assert b.sim.pdos.rpdo[1].can_id == 0x333 and not b.sim.pdos.rpdo[0].valid
        assert b.sim.syncs == rec.channels["position_demand"].size
    assert path.runs[-1].missed == 0
