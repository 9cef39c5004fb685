"""The simulated world: bit times to the bit, arbitration, virtual and real time, the host bus."""

from __future__ import annotations

import math
import re
import time

import can
import canopen
import numpy as np
import pytest

from canfftune_sim.canbus import HostBus, frame_bits
from canfftune_sim.hosttiming import HostTiming, Latency
from canfftune_sim.node import EDS_PATH
from canfftune_sim.sdo_block import install
from canfftune_sim.world import World


# --------------------------------------------------------------------------- bit times
def _reference_bits(ident: int, data: bytes, extended: bool = False) -> int:
    """An independent count: the frame as a string of '0'/'1', CRC by polynomial long
    division, stuffing by scanning for runs of five."""
    rtr, n = "0", len(data)
    if extended:
        head = "0" + f"{ident >> 18:011b}" + "11" + f"{ident & 0x3FFFF:018b}" + rtr + "00"
    else:
        head = "0" + f"{ident:011b}" + rtr + "00"
    body = head + f"{n:04b}" + "".join(f"{b:08b}" for b in data)
    # CRC-15: remainder of body * x^15 divided by x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1
    poly = "1100010110011001"
    work = list(body + "0" * 15)
    for i in range(len(body)):
        if work[i] == "1":
            for j, p in enumerate(poly):
                work[i + j] = str(int(work[i + j]) ^ int(p))
    stuffed_region = body + "".join(work[len(body) :])
    out, run, last = [], 0, ""
    for bit in stuffed_region:
        out.append(bit)
        run = run + 1 if bit == last else 1
        last = bit
        if run == 5:
            comp = "1" if bit == "0" else "0"
            out.append(comp)
            last, run = comp, 1
    stuffed = "".join(out)
    assert not re.search("000000|111111", stuffed)
    return len(stuffed) + 13


@pytest.mark.parametrize("n", range(9))
def test_frame_bits_equal_an_independent_count(n):
    rng = np.random.default_rng(n)
    for _ in range(40):
        ident = int(rng.integers(0, 0x800))
        data = bytes(rng.integers(0, 256, n, dtype=np.uint8))
        got = frame_bits(can.Message(arbitration_id=ident, data=data, is_extended_id=False))
        assert got == _reference_bits(ident, data)
        # CiA / Bosch: 47 + 8n bits plus at most floor((34 + 8n - 1) / 4) stuff bits
        assert 47 + 8 * n <= got <= 47 + 8 * n + (34 + 8 * n - 1) // 4


def test_frame_bits_extended_and_worst_cases():
    for n in (0, 4, 8):
        data = bytes(range(n))
        msg = can.Message(arbitration_id=0x1ABCDE, data=data, is_extended_id=True)
        assert frame_bits(msg) == _reference_bits(0x1ABCDE, data, extended=True)
        assert frame_bits(msg) >= 67 + 8 * n
    # all-zero data stuffs heavily; SYNC (id 0x80, no data) is 47 bits plus its stuffing
    zeros = can.Message(arbitration_id=0, data=bytes(8), is_extended_id=False)
    assert frame_bits(zeros) == _reference_bits(0, bytes(8))
    sync = can.Message(arbitration_id=0x80, data=b"", is_extended_id=False)
    assert frame_bits(sync) == _reference_bits(0x80, b"")


# --------------------------------------------------------------------------- a scripted node
class Recorder:
    """A node that records what reaches it and sends scripted frames at given times."""

    def __init__(self, world: World, sends: list[tuple[float, can.Message]] | None = None):
        self.world = world
        self.got: list[can.Message] = []
        self.sends = sorted(sends or [], key=lambda s: s[0])
        self.port = world.attach(self, "recorder")

    def next_wakeup(self) -> float:
        return self.sends[0][0] if self.sends else math.inf

    def wake(self) -> None:
        while self.sends and self.sends[0][0] <= self.world.now:
            self.port.send(self.sends.pop(0)[1])

    def on_frame(self, msg):
        self.got.append(msg)


def _msg(ident, data=b""):
    return can.Message(arbitration_id=ident, data=data, is_extended_id=False)


def test_frames_take_their_wire_time_and_lowest_id_wins():
    with World(bitrate_bit_s=500_000) as w:
        a = Recorder(w, [(0.001, _msg(0x300, b"\x01" * 8)), (0.001, _msg(0x300, b"\x02"))])
        b = Recorder(w, [(0.001, _msg(0x100, b"\x03" * 4))])
        sink = Recorder(w)
        w.run_until(0.01)
        ids = [m.arbitration_id for m in sink.got]
        assert ids == [0x100, 0x300, 0x300]  # 0x100 wins arbitration at t = 1 ms
        t = 0.001
        for m, sent in zip(
            sink.got,
            (_msg(0x100, b"\x03" * 4), _msg(0x300, b"\x01" * 8), _msg(0x300, b"\x02")),
            strict=True,
        ):
            t += frame_bits(sent) / 500_000
            assert m.timestamp == pytest.approx(t, abs=1e-12)
        assert [m.arbitration_id for m in a.got] == [0x100]  # nobody hears itself
        assert [m.arbitration_id for m in b.got] == [0x300, 0x300]
        assert w.wire.stats.frames == 3
        assert w.now == 0.01


def test_virtual_time_moves_only_when_asked():
    with World() as w:
        sink = Recorder(w)
        Recorder(w, [(0.5, _msg(0x123, b"x"))])
        time.sleep(0.01)
        assert w.now == 0.0 and not sink.got
        w.clock.sleep_until(0.4)
        assert w.now == 0.4 and not sink.got
        w.clock.sleep(0.2)
        assert len(sink.got) == 1 and w.now == pytest.approx(0.6)


def test_host_send_settles_the_wire_and_own_messages_come_back():
    with World() as w:
        sink = Recorder(w)
        bus = HostBus(w.channel, receive_own_messages=True)
        try:
            bus.send(_msg(0x80))
            assert len(sink.got) == 1  # delivered before send() returned (virtual mode)
            assert w.now == pytest.approx(frame_bits(_msg(0x80)) / 1e6)
            own = bus.recv(1.0)
            assert own is not None and own.arbitration_id == 0x80 and not own.is_rx
            assert own.timestamp == pytest.approx(w.now)
        finally:
            bus.shutdown()


def test_python_can_opens_the_host_bus_by_name():
    with World(bitrate_bit_s=250_000) as w:
        bus = can.Bus(interface="canfftune_sim", channel=w.channel)
        try:
            assert isinstance(bus, HostBus)
        finally:
            bus.shutdown()
        with pytest.raises(can.CanInitializationError, match="250000"):
            can.Bus(interface="canfftune_sim", channel=w.channel, bitrate=500_000)
    with pytest.raises(can.CanInitializationError, match="no simulated CAN bus"):
        can.Bus(interface="canfftune_sim", channel="nothing-here")


def test_send_periodic_is_timed_by_the_world():
    with World() as w:
        sink = Recorder(w)
        bus = HostBus(w.channel)
        try:
            task = bus.send_periodic(_msg(0x80), 0.002)
            w.clock.sleep_until(0.0101)
            task.stop()
            w.clock.sleep(0.01)
        finally:
            bus.shutdown()
        starts = [m.timestamp - frame_bits(_msg(0x80)) / 1e6 for m in sink.got]
        assert starts == pytest.approx([0.0, 0.002, 0.004, 0.006, 0.008, 0.010], abs=1e-12)


# --------------------------------------------------------------------------- SDO over the wire
class SdoNode:
    """canopen's LocalNode (with the sim's block-transfer server) fed by the world."""

    def __init__(self, world: World, node_id: int = 5):
        self.port = world.attach(self, "sdo-node")
        self.net = canopen.Network(self.port)
        self.node = canopen.LocalNode(node_id, str(EDS_PATH))
        self.net.add_node(self.node)
        install(self.node)
        self.blob = bytes(range(256)) * 200

        def read(index, subindex, od):
            return self.blob if index == 0x2021 else None

        self.node.add_read_callback(read)

    def next_wakeup(self):
        return math.inf

    def wake(self):
        pass

    def on_frame(self, msg):
        self.net.notify(msg.arbitration_id, msg.data, msg.timestamp)


def _client(w: World, node_id: int = 5):
    net = canopen.Network(HostBus(w.channel))
    net.NOTIFIER_CYCLE = 0.05
    net.connect()
    remote = canopen.RemoteNode(node_id, canopen.ObjectDictionary())
    net.add_node(remote)
    remote.sdo.RESPONSE_TIMEOUT = 0.5
    return net, remote


def test_sdo_round_trip_costs_the_wire_time_of_its_two_frames():
    with World() as w:
        SdoNode(w)
        net, remote = _client(w)
        try:
            w.wire.start_log()
            t0 = w.now
            data = remote.sdo.upload(0x1000, 0)
            log = w.wire.take_log()
        finally:
            net.disconnect()
        assert len(data) == 4 and len(log) == 2
        assert w.now - t0 == pytest.approx(sum(e - s for s, e, _ in log), rel=1e-9)


def test_block_upload_takes_the_wire_time_of_its_frames():
    with World() as w:
        node = SdoNode(w)
        net, remote = _client(w)
        try:
            w.wire.start_log()
            before = w.wire.stats.bits
            t0 = w.now
            with remote.sdo.open(0x2021, 0, "rb", block_transfer=True) as f:
                got = f.read()
            elapsed = w.now - t0
            bits = w.wire.stats.bits - before
            log = w.wire.take_log()
        finally:
            net.disconnect()
        assert got == node.blob
        segments = -(-len(node.blob) // 7)
        acks = -(-segments // 127)
        # initiate and its answer, start, the segments, one ack per block, end and its answer
        assert len(log) == 3 + segments + acks + 2
        assert elapsed == pytest.approx(bits / 1e6, rel=0.01)


# --------------------------------------------------------------------------- host timing model
def test_host_timing_model_statistics():
    """The measured model: round trip SYNC -> TPDO (send + ~0.31 ms of wire and drive +
    receive) median ~0.65 ms, p99 ~1.7 ms, worst within 10 ms; ~1 % beyond a 2 ms cycle."""
    h = HostTiming.measured(seed=3, stall_rate_hz=0.0)
    n = 200_000
    rt = np.array([h.send_latency_s() + 0.31e-3 + h.receive_latency_s() for _ in range(n)])
    assert np.median(rt) == pytest.approx(0.65e-3, rel=0.1)
    assert np.percentile(rt, 99) == pytest.approx(1.7e-3, rel=0.35)
    assert rt.max() < 10e-3
    assert 0.005 < np.mean(rt > 2e-3) < 0.02
    late = np.array([h.wake_lateness_s() for _ in range(25_000)])
    assert 5 <= np.sum(late > 0.8e-3) / 10 <= 13  # per 2500 cycles


def test_host_timing_is_seeded_and_ideal_is_exact():
    a, b = HostTiming.measured(seed=7), HostTiming.measured(seed=7)
    assert [a.receive_latency_s() for _ in range(50)] == [b.receive_latency_s() for _ in range(50)]
    ideal = HostTiming.ideal()
    assert ideal.wake_lateness_s(1.0) == ideal.send_latency_s() == 0.0
    assert Latency(1e-3).draw(np.random.default_rng(0)) == 1e-3


def test_stalls_arrive_at_their_rate():
    h = HostTiming.measured(seed=1, stall_rate_hz=1.0)
    for k in range(100_000):  # 200 s of 500 Hz wake-ups
        h.wake_lateness_s(k * 0.002)
    assert 160 <= h.stalls <= 240


def test_virtual_runs_are_deterministic():
    def run():
        with World(timing=HostTiming.measured(seed=11)) as w:
            sink = Recorder(w)
            bus = HostBus(w.channel)
            try:
                for k in range(200):
                    w.clock.sleep_until(k * 0.002)
                    bus.send(_msg(0x80))
            finally:
                bus.shutdown()
            return [m.timestamp for m in sink.got]

    assert run() == run()


# --------------------------------------------------------------------------- real time
def test_realtime_world_follows_the_wall_clock():
    with World(mode="realtime") as w:
        start = w.clock.now()
        Recorder(w, [(start + 0.05, _msg(0x123, b"x"))])
        sink = Recorder(w)
        bus = HostBus(w.channel)
        try:
            bus.send(_msg(0x80))
            w.clock.sleep_until(start + 0.1)
        finally:
            bus.shutdown()
        assert [m.arbitration_id for m in sink.got] == [0x80, 0x123]
        assert sink.got[1].timestamp == pytest.approx(
            start + 0.05 + frame_bits(_msg(0x123, b"x")) / 1e6, abs=1e-9
        )


def test_gateway_bridges_a_real_bus():
    channel = f"gw-{time.monotonic_ns()}"
    outside = can.Bus(interface="virtual", channel=channel)
    inner = can.Bus(interface="virtual", channel=channel)
    try:
        with World(mode="realtime") as w:
            sink = Recorder(w)
            w.gateway(inner)
            outside.send(_msg(0x601, b"\x40\x00\x10\x00\0\0\0\0"))
            deadline = time.monotonic() + 2.0
            while not sink.got and time.monotonic() < deadline:
                time.sleep(0.005)
            assert sink.got and sink.got[0].arbitration_id == 0x601
            sink.port.send(_msg(0x581, b"\x43\x00\x10\x00\x92\x01\x02\x00"))
            got = outside.recv(2.0)
            assert got is not None and got.arbitration_id == 0x581
    finally:
        inner.shutdown()
        outside.shutdown()


def test_the_host_adapter_keeps_the_order_of_frames():
    """Latencies are drawn per frame, but an adapter is a FIFO: nothing overtakes."""
    timing = HostTiming(5, send=Latency(0.2e-3, 1.5), receive=Latency(0.3e-3, 1.5))
    with World(timing=timing) as w:
        sends = [(k * 20e-6, _msg(0x181, bytes([k % 256]))) for k in range(300)]
        Recorder(w, sends)
        sink = Recorder(w)
        bus = HostBus(w.channel)
        try:
            for k in range(300):
                bus.send(_msg(0x201, bytes([k % 256])))
            w.clock.sleep(0.5)
            got = [bus.recv(0) for _ in range(300)]
        finally:
            bus.shutdown()
        assert [m.data[0] for m in got if m is not None] == [k % 256 for k in range(300)]
        times = [m.timestamp for m in got if m is not None]
        assert times == sorted(times)
        assert [m.data[0] for m in sink.got if m.arbitration_id == 0x201] == [
            k % 256 for k in range(300)
        ]
