"""serve() over python-can-remote: the sim in another process (or thread), a client in this one.

The hub serve() starts listens on 127.0.0.1 only; port 0 lets it pick a free port, which it reports
through ``on_ready`` (no port race). Subprocesses are always terminated.
"""

from __future__ import annotations

import selectors
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import can
import canopen
import numpy as np
import pytest

from canfftune_sim.node import EDS_PATH
from canfftune_sim.serve import (
    RemoteAddress,
    RemoteHub,
    open_bus,
    parse_remote_channel,
    remote_reachable,
    serve,
)
from canfftune_sim.world import World

PROFILE = Path(__file__).resolve().parents[2] / "profiles" / "paper-axis.toml"
NODE_ID = 1

SERVER_CODE = """
import sys
from canfftune_sim.serve import serve
serve(sys.argv[1], "remote", "127.0.0.1:0", on_ready=lambda d: print("READY", d, flush=True))
"""


@contextmanager
def sim_subprocess() -> Iterator[str]:
    """Run serve() in a subprocess; yield the hub's channel (ws://127.0.0.1:<port>/)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", SERVER_CODE, str(PROFILE)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        with selectors.DefaultSelector() as sel:
            sel.register(proc.stdout, selectors.EVENT_READ)
            if not sel.select(timeout=20.0):
                raise TimeoutError("the sim subprocess did not get ready")
        line = proc.stdout.readline()
        assert line.startswith("READY"), (line, proc.stderr.read() if proc.poll() else "")
        yield line.split()[-1]
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)  # serve() returns on KeyboardInterrupt
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()


@contextmanager
def remote_client(channel: str) -> Iterator[canopen.RemoteNode]:
    bus = can.Bus(interface="remote", channel=channel)
    network = canopen.Network(bus)
    network.NOTIFIER_CYCLE = 0.05
    try:
        network.connect()
        node = network.add_node(NODE_ID, str(EDS_PATH))
        node.sdo.RESPONSE_TIMEOUT = 1.0
        yield node
    finally:
        network.disconnect()


def test_parse_remote_channel() -> None:
    assert parse_remote_channel(None) == RemoteAddress("127.0.0.1", 54701)
    assert parse_remote_channel("localhost:1234") == RemoteAddress("localhost", 1234)
    assert parse_remote_channel("ws://127.0.0.1:99/") == RemoteAddress("127.0.0.1", 99)
    assert parse_remote_channel("127.0.0.1:0").port == 0
    with pytest.raises(ValueError, match="remote channel"):
        parse_remote_channel("http://127.0.0.1:5/")


def test_cross_process_client_reads_the_sim() -> None:
    with sim_subprocess() as channel:
        address = parse_remote_channel(channel)
        assert address.host == "127.0.0.1"
        with remote_client(channel) as node:
            assert node.sdo[0x1018][1].raw == 0x00000CAF
            assert node.sdo[0x1018][2].raw == 0x00FEED01
            node.sdo[0x2001][4].raw = 2006.5
            assert node.sdo[0x2001][4].raw == 2006.5
            table = struct.pack("<2000i", *range(0, 2000 * 256, 256))
            with node.sdo.open(0x2010, 0, "wb", block_transfer=True, size=len(table)) as f:
                f.write(table)
            with node.sdo.open(0x2010, 0, "rb", block_transfer=True) as f:
                assert f.read() == table
            assert node.sdo[0x2011][3].raw == 2000


def test_hub_listens_on_loopback_only() -> None:
    hub = RemoteHub(0, virtual_channel="test-remote-hub-loopback")
    try:
        host, port = hub.server.server_address[:2]
        assert host == "127.0.0.1"
        assert remote_reachable(RemoteAddress("127.0.0.1", port))
        # another loopback address on the same port is not served (the socket is not 0.0.0.0)
        assert not remote_reachable(RemoteAddress("127.0.0.2", port), timeout_s=0.2)
    finally:
        hub.close()


def test_serve_joins_a_running_hub_instead_of_starting_one() -> None:
    hub = RemoteHub(0, virtual_channel="test-remote-join")
    stop = threading.Event()
    ready: list[str] = []
    got_ready = threading.Event()

    def on_ready(description: str) -> None:
        ready.append(description)
        got_ready.set()

    thread = threading.Thread(
        target=serve,
        args=(PROFILE, "remote", hub.address.channel),
        kwargs={"stop": stop, "on_ready": on_ready},
    )
    thread.start()
    try:
        assert got_ready.wait(10.0)
        assert ready[0].endswith(f"remote {hub.address.channel}")  # joined, no hub of its own
        with remote_client(hub.address.channel) as node:
            assert node.sdo[0x1008].raw == "canfftune sim feed drive"
    finally:
        stop.set()
        thread.join(10.0)
        hub.close()
    assert not thread.is_alive()


def test_non_local_host_without_a_hub_is_an_error() -> None:
    with pytest.raises(ConnectionError, match="only on"):
        open_bus("remote", "192.0.2.1:9")  # TEST-NET-1: nothing answers


def test_serve_on_a_virtual_bus_until_stopped() -> None:
    stop = threading.Event()
    got_ready = threading.Event()
    thread = threading.Thread(
        target=serve,
        args=(PROFILE, "virtual", "test-remote-serve-virtual"),
        kwargs={"stop": stop, "on_ready": lambda d: got_ready.set()},
    )
    thread.start()
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.02
    try:
        assert got_ready.wait(10.0)
        network.connect(interface="virtual", channel="test-remote-serve-virtual")
        node = network.add_node(NODE_ID, str(EDS_PATH))
        assert node.sdo[0x1000].raw == 0x00020192
    finally:
        network.disconnect()
        stop.set()
        thread.join(10.0)
    assert not thread.is_alive()


def test_a_hub_clients_periodic_frame_is_timed_by_the_world() -> None:
    """python-can-remote runs a client's ``send_periodic`` in the hub: on the served world it is
    the world's own periodic task (as SocketCAN's broadcast manager), on the wire at exact
    multiples of the period, stopped when the client stops it; the client's echo carries the
    wire time on python-can's time base (time.time)."""
    period_s, n = 0.002, 25
    world = World("realtime")
    hub = RemoteHub(0, world=world)
    client = can.Bus(interface="remote", channel=hub.address.channel, receive_own_messages=True)
    try:
        world.wire.start_frames()
        task = client.send_periodic(
            can.Message(arbitration_id=0x80, data=b"", is_extended_id=False), period_s
        )
        echoes: list[float] = []
        while len(echoes) < n:
            msg = client.recv(2.0)
            assert msg is not None, "no periodic frame within 2 s"
            if msg.arbitration_id == 0x80:
                echoes.append(msg.timestamp)
        task.stop()
        last = echoes[-1]
        while (msg := client.recv(0.05)) is not None:  # frames already sent before the stop
            last = msg.timestamp
        with world.lock:
            starts = [t for t, _, m in world.wire.take_frames() if m.arbitration_id == 0x80]
        assert len(starts) >= n
        assert np.diff(starts) == pytest.approx(period_s, abs=1e-9)  # the world's deadlines
        # the echoes carry the wire's spacing (receive times would scatter by far more); a
        # wall-clock step between two of them (NTP: time.time() moved 0.5 ms against
        # time.monotonic() once in CI) moves one interval, so one may differ
        exact = np.abs(np.diff(echoes) - period_s) <= 5e-6
        assert exact.sum() >= len(echoes) - 2, np.diff(echoes)
        assert abs(echoes[0] - time.time()) < 5.0  # on time.time(), not time.monotonic()
        step = (echoes[-1] - echoes[0]) - (len(echoes) - 1) * period_s  # a wall-clock step
        assert client.recv(5 * period_s) is None and last == pytest.approx(
            echoes[0] + step + (len(starts) - 1) * period_s, abs=5e-6
        )
    finally:
        client.shutdown()
        hub.close()
        world.close()
