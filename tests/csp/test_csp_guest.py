"""The CSP stream as a guest on the bus, through `canfftune tune --sim`: paced on another
producer's SYNC with ``--sync external`` (the tool then sends none), refused when that SYNC does
not fit the profile, and stopped within a cycle or two by an alarm (an EMCY) mid-stream."""

from __future__ import annotations

import json

import pytest

from canfftune_sim.faults import At, Emcy, FaultPlan

from ..cli.guest_helpers import error_line, patched_sessions, plc_sync, tune

CSP = "profiles/paper-axis-csp.toml"


def test_sync_external_paces_the_stream_on_the_machine_sync(tmp_path, monkeypatch):
    made = patched_sessions(monkeypatch, setup=plc_sync(0.002))
    r = tune("--profile", CSP, "--sync", "external", "--out", tmp_path)
    assert r.exit_code == 0, r.stderr
    doc = json.loads(r.stdout)
    frames = made[0].world.wire.take_frames()
    syncs = {who for _, who, m in frames if m.arbitration_id == 0x80}
    assert syncs == {"host-0"}  # the PLC's only: the tool sent no SYNC
    assert doc["bus"]["external_sync"]["cob_id"] == 0x80
    for run in doc["stream"]:
        assert run["late_setpoints_moving"] == 0, run
    assert doc["tracking"]["ratio"] > 10, doc["tracking"]


def test_sync_external_at_another_rate_is_refused_before_motion(tmp_path, monkeypatch):
    made = patched_sessions(monkeypatch, setup=plc_sync(0.004))
    r = tune("--profile", CSP, "--sync", "external", "--out", tmp_path)
    assert r.exit_code == 1
    assert error_line(r.stderr).startswith(
        "error: check failed: the external SYNC runs at 250 Hz, the profile's csp.cycle_hz is "
        "500 Hz: set cycle_hz"
    )
    moved = [m for _, who, m in made[0].world.wire.take_frames() if m.arbitration_id == 0x201]
    assert moved == []  # not one setpoint


@pytest.mark.parametrize("cycle", [3000])
def test_an_emcy_mid_stream_stops_it_within_two_cycles(tmp_path, monkeypatch, cycle):
    """Over-current reported while the drive keeps following: the stream checks the alarms
    every cycle (it sends no SDO that would), stops sending, the drive is disabled."""
    made = patched_sessions(
        monkeypatch,
        faults=FaultPlan(emcys=(Emcy(At(program_cycle=cycle), 0x2310, 0x03),)),
        setup=lambda s: s.world.wire.start_frames(),
    )
    r = tune("--profile", CSP, "--out", tmp_path)
    assert r.exit_code == 1
    line = error_line(r.stderr)
    assert "EMCY 0x2310" in line and "old gains restored" in line, line
    frames = made[0].world.wire.take_frames()
    t_emcy = next(t for t, _, m in frames if m.arbitration_id == 0x081)
    after = [t for t, who, m in frames if m.arbitration_id == 0x201 and t > t_emcy]
    assert len(after) <= 2, [f"{(t - t_emcy) * 1e3:.2f} ms" for t in after]
    drive = made[0].drive
    assert drive.state.name in ("SWITCH_ON_DISABLED", "READY_TO_SWITCH_ON")
