"""The bus log through the command line: every `tune` writes the frames it saw and sent into its
run folder (python-can's writers: .blf by default, .asc and .log by suffix), and
`canfftune identify --bus-log FILE --profile P` re-identifies the run from it offline with the
same result, also when frames were lost and block transfers repeated."""

from __future__ import annotations

import json

import can
import pytest
from click.testing import CliRunner

from canfftune.cli import main
from canfftune_sim.canbus import frame_bits
from canfftune_sim.faults import FaultPlan
from tests.helpers import run_dir

from .guest_helpers import error_line, fast_profile, patched_sessions, tune


def same_fit(again, run):
    """The same recording, the same fit, to the digits the tool prints and beyond: the run
    takes the velocity from the position actual it rebuilds from the table it sent and the
    drive's position error; offline the same from the log's table download, relative to the
    start (the run's start demand is not in the log)."""
    for key in ("parameters",):
        for name, value in run[key].items():
            assert again[key][name] == pytest.approx(value, rel=1e-6), name
    for name, gain in run["gains"].items():
        assert again["gains"][name]["value"] == pytest.approx(gain["value"], rel=1e-6), name


def identify_log(log, profile):
    r = CliRunner().invoke(
        main, ["identify", "--bus-log", str(log), "--profile", str(profile), "--json"]
    )
    assert r.exit_code == 0, r.stderr
    return json.loads(r.stdout)


@pytest.mark.parametrize("name", [None, "support.asc", "support.log"])
def test_the_run_is_re_identified_from_its_bus_log(tmp_path, name):
    profile = fast_profile(tmp_path)
    args = [] if name is None else ["--bus-log", tmp_path / name]
    r = tune("--profile", profile, "--out", tmp_path / "runs", *args)
    assert r.exit_code == 0, r.stderr
    run = json.loads(r.stdout)
    log = run_dir(tmp_path / "runs") / "bus.blf" if name is None else tmp_path / name
    assert run["bus"]["bus_log"] == str(log) and log.stat().st_size > 0
    again = identify_log(log, profile)
    same_fit(again, run)
    # the test program recorded no current command: the current loop (and so the lead) is
    # the probe's, taken from the probe's recording in the log as the run took it
    assert run["current_loop"]["source"] == again["current_loop"]["source"] == "probe"
    assert again["current_loop"]["tau_s"] == pytest.approx(run["current_loop"]["tau_s"], rel=1e-9)
    frames = list(can.LogReader(str(log)))
    sent = {m.arbitration_id for m in frames if not m.is_rx}
    received = {m.arbitration_id for m in frames if m.is_rx}
    assert sent == {0x601} and {0x581, 0x701} <= received  # the heartbeat 0x77F: see README


def test_the_run_s_bus_use_is_every_frame_on_the_wire_and_the_log_writes_them(
    tmp_path, monkeypatch
):
    """One count of the tool's frames (the network's meter): it equals what the simulated wire
    carried since the tool's bus opened (frames, data bytes, bits by the sim's own frame
    length); the bus log holds the same frames but the tool's own heartbeat (the adapter's)."""
    made = patched_sessions(monkeypatch, setup=lambda s: s.world.wire.start_frames())
    r = tune("--profile", fast_profile(tmp_path), "--out", tmp_path)
    assert r.exit_code == 0, r.stderr
    bus = json.loads(r.stdout)["bus"]
    wire = [m for _, _, m in made[0].world.wire.take_frames()]
    assert bus["bitrate_bit_s"] == 1_000_000 and bus["frames"] == len(wire) > 1000
    assert bus["payload_bytes"] == sum(len(m.data) for m in wire)
    assert bus["wire_time_s"] == pytest.approx(sum(map(frame_bits, wire)) / 1e6, rel=1e-12)
    heartbeats = sum(1 for m in wire if m.arbitration_id == 0x700 + bus["tool_node_id"])
    logged = list(can.LogReader(str(run_dir(tmp_path) / "bus.blf")))
    assert heartbeats > 0 and len(logged) == len(wire) - heartbeats


def test_lost_frames_and_repeated_transfers_are_reassembled_as_the_tool_did(tmp_path, monkeypatch):
    made = patched_sessions(monkeypatch, faults=FaultPlan(seed=2, drop=0.0005))
    profile = fast_profile(tmp_path)
    r = tune("--profile", profile, "--out", tmp_path)
    assert r.exit_code == 0, r.stderr
    assert made[0].drive.faults.injected["drop"] > 0
    log = run_dir(tmp_path) / "bus.blf"
    requests = [bytes(m.data) for m in can.LogReader(str(log)) if m.arbitration_id == 0x601]
    uploads, short_acks, blksize = 0, 0, 127
    for d in requests:  # the tool's block size shrinks with the losses (bus/block.py)
        if d[0] & 0xE3 == 0xA0:  # an upload (re)started, with its block size
            uploads, blksize = uploads + 1, d[4]
        elif d[0] == 0xA2:  # a sub-block acknowledged: ackseq, the next block size
            short_acks += d[1] < blksize
            blksize = d[2]
    # each upload's last sub-block may be short; more short ones are segments sent again
    assert uploads >= 3 and short_acks > uploads
    again = identify_log(log, profile)
    same_fit(again, json.loads(r.stdout))


def test_no_bus_log(tmp_path):
    r = tune(
        "--profile", fast_profile(tmp_path), "--out", tmp_path / "runs", "--no-bus-log", "--dry-run"
    )
    assert r.exit_code == 0, r.stderr
    assert not list(run_dir(tmp_path / "runs").glob("bus.*"))
    assert json.loads(r.stdout)["bus"]["bus_log"] is None


@pytest.mark.parametrize(
    "args,words",
    [
        (["--bus-log", "x.txt"], "a bus log ends in .blf, .asc, .log"),
        (["--bus-log", "x.blf", "--no-bus-log"], "give --bus-log FILE or --no-bus-log, not both"),
    ],
)
def test_bad_bus_log_options(tmp_path, args, words):
    r = tune("--profile", fast_profile(tmp_path), *args)
    assert r.exit_code == 2 and words in error_line(r.stderr)


def test_identify_from_a_bus_log_needs_a_table_profile(tmp_path):
    log = tmp_path / "x.blf"
    with can.Logger(str(log)) as w:
        w.on_message_received(can.Message(arbitration_id=0x701, data=b"\x05", is_extended_id=False))
    r = CliRunner().invoke(main, ["identify", "--bus-log", str(log)])
    assert r.exit_code == 2 and "--bus-log needs --profile" in error_line(r.stderr)
    r = CliRunner().invoke(
        main, ["identify", "--bus-log", str(log), "--profile", "profiles/paper-axis-csp.toml"]
    )
    assert (
        r.exit_code == 1
        and "a CSP run's TPDOs cannot be re-assembled offline yet" in error_line(r.stderr)
    )
    r = CliRunner().invoke(
        main, ["identify", "--bus-log", str(log), "--profile", str(fast_profile(tmp_path))]
    )
    assert r.exit_code == 1
    assert error_line(r.stderr) == (
        f"error: {log}: no identification recording of node 1 in the log (0 recordings, 0 tables "
        "recorded with the measured current and a position: the probe's and the test program's "
        "are needed)"
    )
