"""Other nodes and masters on the bus, through `canfftune tune --sim` with more on the simulated
wire: a second simulated drive, a "PLC" host that sends SYNC, NMT or SDO requests. The tool
listens before it sends, refuses in one line what it cannot share the bus with, uses the SYNC
another producer sends only with ``--sync external``, and never sends a frame to another node
(every frame it put on the wire is checked)."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import can
import pytest

from .guest_helpers import error_line, fast_profile, patched_sessions, plc, plc_sync, tune

CSP = "profiles/paper-axis-csp.toml"


def _heartbeat(session, node_id: int, period_ms: int) -> None:
    """Start the heartbeat of the simulated drive ``node_id`` (its 0x1017)."""
    drive = next(d for d in session.drives if d.config.node_id == node_id)
    with session.world.lock:
        drive.node.set_data(0x1017, 0, struct.pack("<H", period_ms))
        drive.requests.clear()  # what the tool asks starts here


def _tool_frames(session, plc_names=()) -> list[can.Message]:
    """The frames the tool's bus put on the wire (the host buses but the PLC's)."""
    return [
        m
        for _, who, m in session.world.wire.take_frames()
        if who.startswith("host-") and who not in plc_names
    ]


def _addressed_to_node_1_only(frames: list[can.Message]) -> None:
    for m in frames:
        cob, data = m.arbitration_id, bytes(m.data)
        if cob == 0x000:
            assert data[1] == 1, f"NMT {data.hex()} not to node 1"
        else:
            assert cob in (0x601, 0x77F, 0x080) or 0x200 <= cob < 0x580 and cob & 0x7F == 1, (
                f"0x{cob:03X} {data.hex()}"
            )


def test_a_second_node_hears_nothing_from_the_tool(tmp_path, monkeypatch):
    profile = fast_profile(tmp_path)

    def setup(session):
        _heartbeat(session, 5, 100)
        session.world.wire.start_frames()

    made = patched_sessions(monkeypatch, extra=[(profile, 5)], setup=setup)
    r = tune("--profile", profile, "--out", tmp_path)
    assert r.exit_code == 0, r.stderr
    frames = _tool_frames(made[0])
    assert {m.arbitration_id for m in frames} == {0x601, 0x77F}  # SDO to node 1, heartbeat
    assert not [op for op, *_ in made[0].drives[1].requests]  # node 5 was asked nothing
    assert json.loads(r.stdout)["notes"] == ["other nodes on the bus (heartbeat): 5"]


def test_csp_nmt_goes_to_the_drive_only(tmp_path, monkeypatch):
    """The CSP path switches NMT states with canopen's ``node.nmt.state = ...``: those
    commands name node 1, never all nodes, with node 5 on the bus (whatever the run's end)."""

    def setup(session):
        _heartbeat(session, 5, 100)
        session.world.wire.start_frames()

    made = patched_sessions(monkeypatch, extra=[(Path(CSP), 5)], setup=setup)
    tune("--profile", CSP, "--out", tmp_path)
    frames = _tool_frames(made[0])
    nmt = [bytes(m.data) for m in frames if m.arbitration_id == 0]
    assert nmt and all(d[1] == 1 for d in nmt), nmt
    _addressed_to_node_1_only(frames)
    assert not [r for r in made[0].drives[1].requests if r[0] in ("read", "write")]


def test_another_sync_producer_is_refused_before_anything_is_sent(tmp_path, monkeypatch):
    made = patched_sessions(monkeypatch, setup=plc_sync(0.004))
    r = tune("--profile", CSP, "--dry-run", "--out", tmp_path)
    assert r.exit_code == 1
    assert error_line(r.stderr) == (
        "error: another SYNC producer is active (COB-ID 0x080 at 250 Hz); stop it, or pass "
        "--sync external to use its SYNC"
    )
    assert _tool_frames(made[0], ("host-0",)) == []  # listening only: not one frame


def test_sync_external_uses_the_sync_that_is_there(tmp_path, monkeypatch):
    patched_sessions(monkeypatch, setup=plc_sync(0.002))  # the profile's csp.cycle_hz
    r = tune("--profile", CSP, "--dry-run", "--sync", "external", "--out", tmp_path)
    assert r.exit_code == 0, r.stderr
    bus = json.loads(r.stdout)["bus"]
    assert bus["external_sync"]["cob_id"] == 0x80
    assert bus["external_sync"]["period_s"] == pytest.approx(0.002, rel=1e-3)  # receive jitter
    assert bus["survey"]["sync"][0]["rate_hz"] == pytest.approx(500.0, rel=1e-3)


def test_sync_external_without_a_sync_is_refused(tmp_path):
    r = tune("--profile", CSP, "--dry-run", "--sync", "external", "--out", tmp_path)
    assert r.exit_code == 1
    assert error_line(r.stderr) == (
        "error: --sync external: no SYNC on the bus in 0.50 s of listening"
    )


def test_sync_external_needs_a_csp_profile(tmp_path):
    r = tune("--profile", fast_profile(tmp_path), "--sync", "external")
    assert r.exit_code == 2 and "--sync external paces a CSP stream" in error_line(r.stderr)


def _plc_nmt(session):
    start_node_5 = can.Message(arbitration_id=0x000, data=bytes([0x01, 5]), is_extended_id=False)
    plc(session).send_periodic(start_node_5, 0.2)


def test_another_nmt_master_is_refused_for_csp(tmp_path, monkeypatch):
    patched_sessions(monkeypatch, setup=_plc_nmt)
    r = tune("--profile", CSP, "--dry-run", "--out", tmp_path)
    assert r.exit_code == 1
    assert error_line(r.stderr).startswith(
        "error: another NMT master is active (NMT command start to node 5 on COB-ID 0x000 (and "
    )


def test_another_nmt_master_is_noted_when_the_run_sends_no_nmt(tmp_path, monkeypatch):
    patched_sessions(monkeypatch, setup=_plc_nmt)
    r = tune("--profile", fast_profile(tmp_path), "--dry-run", "--out", tmp_path)
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["notes"][0].startswith(
        "another NMT master is active (NMT command start to node 5 on COB-ID 0x000"
    )


def _plc_sdo(delay_s: float):
    """A PLC that reads node 1's device type every 100 ms, from ``delay_s`` on."""

    def setup(session):
        bus = plc(session)
        request = bytes([0x40, 0x00, 0x10, 0, 0, 0, 0, 0])
        read = can.Message(arbitration_id=0x601, data=request, is_extended_id=False)
        t0 = session.world.now + delay_s
        session.world.schedule(t0, lambda: bus.send_periodic(read, 0.1))

    return setup


def test_another_sdo_client_of_the_drive_is_refused(tmp_path, monkeypatch):
    patched_sessions(monkeypatch, setup=_plc_sdo(0.0))
    r = tune("--profile", fast_profile(tmp_path), "--out", tmp_path)
    assert r.exit_code == 1
    assert error_line(r.stderr) == (
        "error: another SDO client talks to node 1 (requests on 0x601 the tool did not send): "
        "stop it (the PLC or another tool) before tuning"
    )


def test_another_sdo_client_that_starts_mid_run_stops_it(tmp_path, monkeypatch):
    made = patched_sessions(monkeypatch, setup=_plc_sdo(2.0))
    r = tune("--profile", fast_profile(tmp_path), "--out", tmp_path)
    assert r.exit_code == 1
    line = error_line(r.stderr)
    assert "failed: another SDO client talks to node 1 (requests on 0x601): stopped" in line
    assert "old gains restored" in line and made[0].drive.std.consumer_heartbeat == 0


def test_the_tools_node_id_in_use_is_refused(tmp_path, monkeypatch):
    profile = fast_profile(tmp_path)
    patched_sessions(monkeypatch, extra=[(profile, 127)], setup=lambda s: _heartbeat(s, 127, 100))
    r = tune("--profile", profile, "--out", tmp_path)
    assert r.exit_code == 1
    assert error_line(r.stderr) == (
        "error: node id 127, the tool's, is in use on the bus (heard 0x77F); give the tool "
        "another ([canopen] tool_node_id or --tool-node-id)"
    )
