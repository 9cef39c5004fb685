"""Connection supervision through `canfftune tune --sim` (in this process, virtual time): the
tool's heartbeat on the wire, the drive's supervision objects set before the first motion and
written back after the last one (and in the backup), the tool stopping on the loss of the
drive's heartbeat, a drive with no free consumer entry refused before anything is written.
The cross-process SIGKILL test is tests/cli/test_guest_kill.py."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from canfftune.cli import main
from canfftune_sim.faults import At, FaultPlan
from tests.helpers import run_dir

from .guest_helpers import error_line, fast_profile, patched_sessions, tune

TOOL_ID = 127
CONSUMER = (TOOL_ID << 16) | 150  # 0x1016:1 for the run: node 127, 150 ms


def _writes(drive, index, sub):
    """The values written to index:sub, in order (the drive's request log)."""
    return [v for op, i, s, v in drive.requests if op == "value" and (i, s) == (index, sub)]


def test_the_run_is_supervised_and_every_setting_comes_back(tmp_path, monkeypatch):
    made = patched_sessions(monkeypatch, setup=lambda s: s.world.wire.start_frames())
    r = tune("--profile", fast_profile(tmp_path), "--out", tmp_path)
    assert r.exit_code == 0, r.stderr
    drive = made[0].drive
    # set for the run (producer 50 ms, quick stop, consumer of node 127 for 150 ms), then back
    assert _writes(drive, 0x1017, 0) == [50, 0]
    assert _writes(drive, 0x6007, 0) == [3, 1]
    assert _writes(drive, 0x1016, 1) == [CONSUMER, 0]
    assert drive.std.consumer_heartbeat == 0 and drive.std.abort_connection == 1
    # ... before the first program start and after the last one
    order = [(i, s, v) for op, i, s, v in drive.requests if op == "value"]
    starts = [k for k, e in enumerate(order) if e == (0x2011, 1, 1)]
    assert order.index((0x1016, 1, CONSUMER)) < starts[0]
    assert order.index((0x1016, 1, 0)) > starts[-1]
    # the tool's heartbeat: 0x77F, state Operational, due every 50 ms of world time; on the
    # wire it waits (lowest priority) for the frames in a block transfer's sub-block
    frames = made[0].world.wire.take_frames()
    beats = np.array([t for t, who, m in frames if m.arbitration_id == 0x77F])
    assert all(bytes(m.data) == b"\x05" for _, _, m in frames if m.arbitration_id == 0x77F)
    k = np.arange(beats.size)
    late = beats - k * 0.05 - np.min(beats - k * 0.05)
    assert late.max() < 0.02, late.max()  # 127 segments of 8 bytes: 16 ms at 1 Mbit/s
    # the drive's heartbeat at 50 ms while supervised
    drive_beats = [t for t, who, m in frames if m.arbitration_id == 0x701 and m.data[0] != 0]
    assert len(drive_beats) > 20
    np.testing.assert_allclose(np.median(np.diff(drive_beats)), 0.05, atol=1e-6)
    # the backup holds what the drive had, in the order it is written back
    backup = json.loads((run_dir(tmp_path) / "backup.json").read_text())
    assert [(o["name"], o["index"], o["subindex"], o["value"]) for o in backup["run_settings"]] == [
        ("heartbeat_consumer", 0x1016, 1, 0),
        ("abort_connection", 0x6007, 0, 1),
        ("heartbeat_producer", 0x1017, 0, 0),
    ]
    doc = json.loads(r.stdout)
    assert doc["bus"]["tool_node_id"] == TOOL_ID and doc["bus"]["heartbeat_ms"] == 50


def test_the_tool_stops_on_the_loss_of_the_drives_heartbeat(tmp_path, monkeypatch):
    """The drive falls silent mid-program (the cable): the tool names the lost heartbeat, and
    the drive, which no longer hears the tool either, quick-stops 150 ms after the last
    heartbeat it got."""
    plan = FaultPlan(silent=At(program_cycle=1000))
    made = patched_sessions(monkeypatch, faults=plan)
    r = tune("--profile", fast_profile(tmp_path), "--tool-node-id", 100, "--out", tmp_path)
    assert r.exit_code == 1
    line = error_line(r.stderr)
    assert line.startswith("error: excite failed: lost the heartbeat of node 1: none for "), line
    assert "(0x1017 = 50 ms, loss after 150 ms); the drive or the bus is gone" in line
    sup = made[0].drive.supervision
    assert made[0].drive.std.consumer_heartbeat == (100 << 16) | 150  # --tool-node-id
    assert made[0].drive.state.name in ("QUICK_STOP_ACTIVE", "FAULT")
    assert sup.loss_s - sup.last_heartbeat_s == pytest.approx(0.150, abs=1e-9)


def test_a_drive_without_a_free_consumer_entry_is_refused_before_anything_is_written(
    tmp_path, monkeypatch
):
    def plc_watched(session):
        session.drive.std.consumer_heartbeat = (5 << 16) | 100  # the PLC's entry

    made = patched_sessions(monkeypatch, setup=plc_watched)
    r = tune("--profile", fast_profile(tmp_path), "--out", tmp_path)
    assert r.exit_code == 1
    assert error_line(r.stderr) == (
        "error: backup failed: node 1 has no free heartbeat consumer entry (0x1016:1 node 5 "
        "100 ms): free one for the tool's node id; drive left untouched (nothing was written or "
        "moved)"
    )
    assert not [op for op, *_ in made[0].drive.requests if op == "value"]


def test_the_loss_time_follows_the_bit_rate(tmp_path, monkeypatch):
    """At 125 kbit/s a sub-block of an SDO block transfer holds the bus for 137 ms, and the
    heartbeats wait behind it: the loss time is 345 ms there (150 ms at 1 Mbit/s), so the run
    is not stopped by a heartbeat that was only late. The recorder in today's 4-byte layout: the
    packed one's shorter uploads leave fewer sub-blocks for a heartbeat to wait behind."""
    made = patched_sessions(monkeypatch, setup=lambda s: s.world.wire.start_frames())
    profile = fast_profile(tmp_path, recorder={"packing": "fixed"})
    r = tune("--profile", profile, "--bitrate", 125_000, "--out", tmp_path)
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["bus"]["heartbeat_timeout_ms"] == 345
    assert made[0].drive.std.consumer_heartbeat == 0  # written back
    frames = made[0].world.wire.take_frames()
    for cob in (0x77F, 0x701):
        t = np.array([t for t, _, m in frames if m.arbitration_id == cob and m.data[0]])
        gap = np.diff(t[(t > t[0] + 1.0)]).max()  # once the run is under way
        assert 0.150 < gap < 0.345, (hex(cob), gap)


def test_a_machines_axes_moving_together_are_each_supervised(tmp_path, monkeypatch):
    profile = fast_profile(tmp_path)
    machine = tmp_path / "m.toml"
    machine.write_text(
        '[machine]\nname = "two"\n'
        + "".join(
            f'[[axis]]\nname = "{n}"\nprofile = "{profile}"\nnode_id = {i}\nindependent = "g"\n'
            for n, i in (("a", 1), ("b", 2))
        )
    )
    made = patched_sessions(monkeypatch, setup=lambda s: s.world.wire.start_frames())
    r = CliRunner().invoke(main, ["tune", "--sim", "--machine", str(machine), "--json"])
    assert r.exit_code == 0, r.stderr
    doc = json.loads(r.stdout)
    assert [a["status"] for a in doc["axes"]] == ["tuned", "tuned"]
    for drive in made[0].drives:
        assert _writes(drive, 0x1016, 1) == [CONSUMER, 0]
    sent = {m.arbitration_id for _, who, m in made[0].world.wire.take_frames() if who == "host-0"}
    assert sent == {0x601, 0x602, 0x77F}
