"""A realtime World's gateway stamps a frame from the real bus with its arrival: while the world
thread is held up (a loaded host), the frame still enters the wire at the time it arrived, in
order with the world's own events, not when the world gets round to it."""

from __future__ import annotations

import threading
import time
import uuid

import can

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
    bus = world.host_bus(arrival=lambda: stamp)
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
