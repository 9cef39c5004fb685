"""A realtime World's gateway stamps a frame from the real bus with its arrival: while the world
thread is held up (a loaded host), the frame still enters the wire at the time it arrived, in
order with the world's own events, not when the world gets round to it."""

from __future__ import annotations

import socket
import threading
import time
import uuid

import can

from canfftune_sim.serve import _arrival, _StampedSocket
from canfftune_sim.world import World


def test_a_frame_enters_the_wire_at_its_arrival_while_the_world_is_late():
    channel = f"gw-{uuid.uuid4().hex[:8]}"
    real, other = (can.Bus(interface="virtual", channel=channel) for _ in range(2))
    world = World("realtime")
    try:
        world.gateway(real)
        world.wire.start_frames()
        fired: list[float] = []
        with world.lock:  # the world thread is held up for 0.3 s
            t_arrival = time.monotonic()
            other.send(can.Message(arbitration_id=0x77F, data=b"\x05", is_extended_id=False))
            world.schedule(t_arrival + 0.1, lambda: fired.append(world.now))
            time.sleep(0.3)
        deadline = time.monotonic() + 2.0
        while not fired and time.monotonic() < deadline:
            time.sleep(0.01)
        frames = world.wire.take_frames()
        start, who = next((t, who) for t, who, m in frames if m.arbitration_id == 0x77F)
        assert who == "gateway" and start - t_arrival < 0.05  # not 0.3 s late
        assert fired and start < fired[0]  # before the event due after its arrival
    finally:
        world.close()
        real.shutdown()
        other.shutdown()


def test_a_host_bus_frame_enters_the_wire_when_sent_while_the_world_is_late():
    """The same for a realtime world's own host bus (a python-can-remote hub's client): send()
    does not wait for the world's lock, and the frame enters the wire at its send time."""
    world = World("realtime")
    bus = world.host_bus()
    try:
        world.wire.start_frames()
        sent: list[tuple[float, float]] = []

        def send() -> None:
            t = time.monotonic()
            bus.send(can.Message(arbitration_id=0x201, data=b"\x01", is_extended_id=False))
            sent.append((t, time.monotonic()))

        with world.lock:  # the world thread is held up
            sender = threading.Thread(target=send)
            sender.start()
            sender.join(1.0)
            assert sent, "send() waited for the world"
            time.sleep(0.2)
        deadline = time.monotonic() + 2.0
        while not world.wire.stats.per_id[0x201] and time.monotonic() < deadline:
            time.sleep(0.01)
        with world.lock:
            start = next(t for t, _, m in world.wire.take_frames() if m.arbitration_id == 0x201)
        assert sent[0][0] <= start <= sent[0][1] + 1e-3  # at its send, not 0.2 s late
    finally:
        bus.shutdown()
        world.close()


def test_a_frame_stamped_with_its_arrival_enters_the_wire_then_in_a_lagging_world():
    """A world that runs ``lag_s`` behind the wall clock puts a frame whose arrival stamp (the
    kernel's, for a python-can-remote hub) is up to that much in the past on the wire at that
    stamp: a hub thread read late does not make the frame late."""
    world = World("realtime", lag_s=0.05)
    stamp = time.monotonic() - 0.02  # the frame reached the machine 20 ms ago
    bus = world.host_bus(arrival=lambda: (stamp, True))
    try:
        world.wire.start_frames()
        bus.send(can.Message(arbitration_id=0x201, data=b"\x01", is_extended_id=False))
        deadline = time.monotonic() + 2.0
        while not world.wire.stats.per_id[0x201] and time.monotonic() < deadline:
            time.sleep(0.01)
        with world.lock:
            start = next(t for t, _, m in world.wire.take_frames() if m.arbitration_id == 0x201)
        assert start == stamp
    finally:
        bus.shutdown()
        world.close()


def test_a_stamp_that_is_only_an_upper_bound_gives_way_to_the_senders_time():
    """Frames a hub thread read late may share the kernel's stamp of the last one (it merges
    what waited into one segment): such a frame enters the wire when its sender handed it over
    (``Message.timestamp``, python-can-remote carries it), not at the merged stamp."""
    world = World("realtime", lag_s=0.05)
    merged = time.monotonic() - 0.002  # the stamp of what arrived last
    bus = world.host_bus(arrival=lambda: (merged, False))
    sent = time.time() - 0.006  # handed over 6 ms ago, on python-can's time base
    try:
        world.wire.start_frames()
        msg = can.Message(timestamp=sent, arbitration_id=0x201, data=b"\x01", is_extended_id=False)
        bus.send(msg)
        deadline = time.monotonic() + 2.0
        while not world.wire.stats.per_id[0x201] and time.monotonic() < deadline:
            time.sleep(0.01)
        with world.lock:
            start = next(t for t, _, m in world.wire.take_frames() if m.arbitration_id == 0x201)
        assert merged - 0.0045 < start < merged - 0.0035  # 4 ms before the merged stamp
    finally:
        bus.shutdown()
        world.close()


def test_a_hub_read_knows_whether_more_bytes_waited_behind_it():
    """The kernel stamps merged segments with the latest part's time; the hub's socket says
    when a read had more bytes behind it, so that its stamp is only an upper bound."""
    server = socket.create_server(("127.0.0.1", 0))
    client = socket.create_connection(server.getsockname())
    client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    conn, _ = server.accept()
    try:
        sock = _StampedSocket(conn)
        for k in range(3):
            client.sendall(bytes([k]) * 8)
            time.sleep(0.002)
        time.sleep(0.02)  # the reader comes late: all three wait
        seen = []
        for _ in range(3):
            buf = bytearray(8)
            assert sock.recv_into(buf, 8) == 8
            got = _arrival()
            assert got is not None
            seen.append(got)
        assert [exact for _, exact in seen] == [False, False, True]
    finally:
        client.close()
        conn.close()
        server.close()
