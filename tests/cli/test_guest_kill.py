"""Connection supervision across processes: `canfftune sim` serves a real-time drive over
python-can-remote, `canfftune tune` moves it from another process and is killed with SIGKILL
mid-move. The drive quick-stops by itself within the heartbeat time (0x1016 watches the tool's
heartbeat, 0x6007 = 3 for the run), which a third client reads by SDO afterwards: the state,
and the drive's own world times of the last heartbeat it got and of its reaction (0x2FF1, the
same monotonic clock as this process'). `canfftune restore` then writes the backed-up settings
back."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import canopen
import pytest

from canfftune_sim.node import EDS_PATH

PROFILE = "profiles/paper-axis.toml"
#: the tool's default loss time where a thread sends its heartbeat (python-can-remote: the
#: hub's cyclic tasks can outlive a killed client), the drive's consumer time for it [s]
HEARTBEAT_TIMEOUT_S = 1.0
HEARTBEAT_S = 0.050
#: 0x6041 state bits of Quick Stop Active (CiA 402)
QUICK_STOP_ACTIVE = 0x07
START_PROGRAM = bytes([0x2F, 0x11, 0x20, 0x01, 0x01, 0, 0, 0])  # 0x2011:1 = 1
POLL_STATUS = bytes([0x40, 0x11, 0x20, 0x02, 0, 0, 0, 0])  # read 0x2011:2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_for_hub(port: int, sim: subprocess.Popen[str]) -> None:
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            return
        except OSError:
            assert sim.poll() is None, sim.stdout.read() if sim.stdout else ""
            time.sleep(0.05)
    raise AssertionError("the simulated drive's hub did not come up")


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "canfftune", *args]


def _until_moving(
    bus: can.BusABC, tool: subprocess.Popen[str], polls: int, starts: int = 2
) -> None:
    """Read (only read) the bus until the tool started its ``starts``-th program (the test
    program: the probe move runs first) and polled it ``polls`` times: the axis is moving."""
    started, seen = 0, 0
    deadline = time.monotonic() + 120
    while seen < polls:
        assert time.monotonic() < deadline and tool.poll() is None, "the run did not get going"
        msg = bus.recv(0.5)
        if msg is None or msg.arbitration_id != 0x601:
            continue
        data = bytes(msg.data)
        started += data == START_PROGRAM
        seen += started >= starts and data == POLL_STATUS


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    for f in (proc.stdout, proc.stderr):
        if f:
            f.close()


def test_sigkill_mid_move_the_drive_quick_stops_within_the_heartbeat_time(tmp_path: Path) -> None:
    pytest.importorskip("can_remote")
    port = _free_port()
    channel = f"ws://127.0.0.1:{port}/"
    sim = subprocess.Popen(
        _cli(
            "sim", "--profile", PROFILE, "--interface", "remote", "--channel", f"127.0.0.1:{port}"
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    tool: subprocess.Popen[str] | None = None
    try:
        _wait_for_hub(port, sim)
        third = can.Bus(interface="remote", channel=channel)  # listens only, until the kill
        try:
            tool = subprocess.Popen(
                _cli("tune", "--profile", PROFILE, "--interface", "remote", "--channel", channel,
                     "--yes", "--out", str(tmp_path)),
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                text=True,
            )  # fmt: skip
            _until_moving(third, tool, polls=10)
            t_kill = time.monotonic()
            tool.send_signal(signal.SIGKILL)
            tool.wait(timeout=10)
            _check_drive(third, t_kill)
        finally:
            third.shutdown()
        _restore_and_check(channel, tmp_path)
    finally:
        if tool is not None:
            _stop(tool)
        _stop(sim)


def _node(bus: can.BusABC) -> tuple[canopen.Network, canopen.RemoteNode]:
    net = canopen.Network(bus)
    net.connect()
    node = net.add_node(1, str(EDS_PATH))
    node.sdo.RESPONSE_TIMEOUT = 1.0
    return net, node


def _settle(node: canopen.RemoteNode) -> None:
    """Read until the answer is this client's: the killed tool's last request can still be
    answered on the shared SDO channel, and canopen refuses that answer (another client)."""
    for _ in range(5):
        try:
            node.sdo.upload(0x1000, 0)
            return
        except canopen.SdoCommunicationError:
            time.sleep(0.2)
    raise AssertionError("the drive's SDO server kept answering another client")


def _check_drive(bus: can.BusABC, t_kill: float) -> None:
    """The drive, read by SDO from this third client: quick-stopped by its own heartbeat
    consumer, within the heartbeat time of the last heartbeat it received."""
    net, node = _node(bus)
    try:
        _settle(node)
        deadline = time.monotonic() + 10
        while (status := node.sdo[0x6041].raw) & 0x6F != QUICK_STOP_ACTIVE:
            assert time.monotonic() < deadline, f"statusword 0x{status:04X}: no quick stop"
            time.sleep(0.05)
        last_heartbeat_s = node.sdo[0x2FF1][1].raw
        reaction_s = node.sdo[0x2FF1][2].raw
        consumer = node.sdo[0x1016][1].raw  # the run's setting, still there
        assert consumer == (127 << 16) | int(1e3 * HEARTBEAT_TIMEOUT_S)
        assert node.sdo[0x6007].raw == 3
        assert node.sdo[0x2011][2].raw == 3  # the program was aborted
    finally:
        net.disconnect()
    # within the heartbeat time of the last heartbeat (the consumer timer, in the drive's time)
    assert 0 < reaction_s - last_heartbeat_s <= HEARTBEAT_TIMEOUT_S + 1e-3
    # the heartbeat came until the tool died (the hub's cyclic task ends with the connection)
    assert last_heartbeat_s > t_kill - HEARTBEAT_S - 0.02
    print(
        f"\nSIGKILL -> last heartbeat at the drive {1e3 * (last_heartbeat_s - t_kill):+.0f} ms, "
        f"quick stop {1e3 * (reaction_s - t_kill):.0f} ms after the kill, "
        f"{1e3 * (reaction_s - last_heartbeat_s):.1f} ms after the last heartbeat"
    )


def _restore_and_check(channel: str, tmp_path: Path) -> None:
    """`canfftune restore` writes the run's settings back (the killed run could not)."""
    backup = next(tmp_path.glob("*/backup.json"))
    p = subprocess.run(
        _cli("restore", str(backup), "--interface", "remote", "--channel", channel),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 0, p.stderr
    bus = can.Bus(interface="remote", channel=channel)
    try:
        net, node = _node(bus)
        try:
            assert node.sdo[0x1016][1].raw == 0 and node.sdo[0x6007].raw == 1
            assert node.sdo[0x1017].raw == 0
        finally:
            net.disconnect()
    finally:
        bus.shutdown()
