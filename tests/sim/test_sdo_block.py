"""BlockSdoServer: block transfers, early write checks, range checks (CiA 301 §7.2.4.3).

A canopen RemoteNode (the client canfftune uses) against a LocalNode serving feed_drive.eds with
the block server on a python-can virtual bus; protocol details byte-exact by scripting frames on a
raw bus, as canopen's own test/test_sdo.py does. No sleeps: a monitor bus on the same virtual
channel is drained synchronously (python-can's virtual bus delivers on send).
"""

from __future__ import annotations

import importlib.resources
import itertools
import random
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field

import can
import canopen
import pytest
from canopen.sdo import SdoAbortedError

from canfftune_sim.sdo_block import BlockSdoServer, install

EDS = str(importlib.resources.files("canfftune_sim").joinpath("feed_drive.eds"))
NODE_ID = 1
TX, RX = 0x600 + NODE_ID, 0x580 + NODE_ID  # client -> server, server -> client
_channels = itertools.count()


class FrameCounter(can.Listener):
    """Counts frames (and keeps them) for a frames-per-byte figure."""

    def __init__(self) -> None:
        self.frames: list[can.Message] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append(msg)


@dataclass
class Pair:
    """A LocalNode with the block server, a RemoteNode client and a monitor, on one channel."""

    channel: str
    server_net: canopen.Network
    client_net: canopen.Network
    monitor: can.BusABC
    local: canopen.LocalNode
    remote: canopen.RemoteNode
    store: dict[str, bytes] = field(default_factory=dict)

    def drain(self) -> FrameCounter:
        """Every frame on the bus since the last drain (delivered on send: no waiting)."""
        counter = FrameCounter()
        while (msg := self.monitor.recv(0)) is not None:
            counter.on_message_received(msg)
        return counter

    def raw_bus(self) -> can.BusABC:
        return can.Bus(interface="virtual", channel=self.channel)


@pytest.fixture
def pair() -> Iterator[Pair]:
    channel = f"test-sdo-block-{next(_channels)}-{random.getrandbits(32):08x}"
    server_net = canopen.Network()
    client_net = canopen.Network()
    server_net.NOTIFIER_CYCLE = client_net.NOTIFIER_CYCLE = 0.02  # quick disconnect
    monitor = can.Bus(interface="virtual", channel=channel)
    try:
        server_net.connect(interface="virtual", channel=channel)
        client_net.connect(interface="virtual", channel=channel)
        local = canopen.LocalNode(NODE_ID, EDS)
        install(local)
        server_net.add_node(local)
        remote = client_net.add_node(NODE_ID, EDS)
        remote.sdo.RESPONSE_TIMEOUT = 0.5
        p = Pair(channel, server_net, client_net, monitor, local, remote)

        def on_read(index: int, subindex: int, od: object) -> bytes | None:
            return p.store.get("record") if index == 0x2021 else None

        def on_write(index: int, subindex: int, od: object, data: bytes) -> None:
            if index == 0x2010:
                p.store["table"] = bytes(data)

        local.add_read_callback(on_read)
        local.add_write_callback(on_write)
        yield p
    finally:
        client_net.disconnect()
        server_net.disconnect()
        monitor.shutdown()


def block_download(p: Pair, data: bytes, index: int = 0x2010) -> FrameCounter:
    p.drain()
    with p.remote.sdo.open(index, 0, "wb", block_transfer=True, size=len(data)) as f:
        f.write(data)
    return p.drain()


def block_upload(p: Pair, index: int = 0x2021, subindex: int = 0) -> tuple[bytes, FrameCounter]:
    p.drain()
    with p.remote.sdo.open(index, subindex, "rb", block_transfer=True) as f:
        data = f.read()
    return data, p.drain()


def payload(n: int) -> bytes:
    return random.Random(n).randbytes(n)


def test_eds_loads_with_types_access_and_ranges() -> None:
    od = canopen.import_od(EDS, NODE_ID)
    kp, kaff, lead = od[0x2000][1], od[0x2001][1], od[0x2001][5]
    assert (kp.data_type, kp.access_type, kp.min, kp.max) == (0x0008, "rw", 0, 1_000_000)
    assert (kaff.min, kaff.max) == (-1_000_000_000, 1_000_000_000)
    assert (lead.min, lead.max) == (0, 100)
    assert (od[0x2020][2].min, od[0x2020][2].max) == (1, 200_000)
    assert od[0x2010].data_type == od[0x2021].data_type == 0x000F
    assert od[0x2010].writable and not od[0x2021].writable
    assert od[0x6060].data_type == 0x0002 and od[0x6060].default == -1
    assert od[0x6078].data_type == 0x0003
    assert not od[0x6041].writable and od[0x6040].writable
    assert od[0x1008].default == "canfftune sim feed drive"


def test_install_replaces_the_stock_server_and_its_subscription(pair: Pair) -> None:
    assert isinstance(pair.local.sdo, BlockSdoServer)
    callbacks = pair.server_net.subscribers[TX]
    assert callbacks == [pair.local.sdo.on_request]


def test_block_download_30k_frames_per_byte(pair: Pair) -> None:
    data = payload(30_000)
    counter = block_download(pair, data)
    assert pair.store["table"] == data
    frames = len(counter.frames)
    # 4286 segments, 34 block acks, initiate + response, end + response
    assert frames == 4286 + 34 + 4
    assert frames / len(data) <= 0.145


def test_block_upload_40k_frames_per_byte(pair: Pair) -> None:
    pair.store["record"] = payload(40_000)
    data, counter = block_upload(pair)
    assert data == pair.store["record"]
    frames = len(counter.frames)
    # 5715 segments, 45 acks, initiate + response, start, end + client's end
    assert frames == 5715 + 45 + 5
    assert frames / len(data) <= 0.145


@pytest.mark.parametrize("size", [1, 6, 7, 8, 889, 890, 100_000])
def test_block_round_trip_sizes(pair: Pair, size: int) -> None:
    data = payload(size)
    block_download(pair, data)
    assert pair.store["table"] == data
    pair.store["record"] = data
    back, _ = block_upload(pair)
    assert back == data


def test_block_of_exactly_127_segments(pair: Pair) -> None:
    data = payload(127 * 7)
    down = block_download(pair, data)
    seqnos = [m.data[0] for m in down.frames if m.arbitration_id == TX][1:-1]
    assert seqnos == list(range(1, 127)) + [0x80 | 127]
    acks = [bytes(m.data[:3]) for m in down.frames if m.arbitration_id == RX][1:-1]
    assert acks == [b"\xa2\x7f\x7f"]
    end = [m for m in down.frames if m.arbitration_id == TX][-1]
    assert end.data[0] == 0xC1  # no unused bytes in the last segment

    pair.store["record"] = data
    back, up = block_upload(pair)
    assert back == data
    seqnos = [m.data[0] for m in up.frames if m.arbitration_id == RX][1:-1]
    assert seqnos == list(range(1, 127)) + [0x80 | 127]
    assert [bytes(m.data[:3]) for m in up.frames if m.data[0] == 0xA2] == [b"\xa2\x7f\x7f"]


def test_890_bytes_take_two_blocks(pair: Pair) -> None:
    down = block_download(pair, payload(890))
    acks = [bytes(m.data[:3]) for m in down.frames if m.arbitration_id == RX][1:-1]
    assert acks == [b"\xa2\x7f\x7f", b"\xa2\x01\x7f"]
    assert len(down.frames) == 128 + 2 + 4


# ------------------------------------------------------------------ scripted, byte-exact
def exchange(bus: can.BusABC, frame: bytes, expect: int = 1) -> list[bytes]:
    """Send one client frame, return the server's next ``expect`` answers."""
    bus.send(can.Message(arbitration_id=TX, data=frame.ljust(8, b"\x00"), is_extended_id=False))
    answers = []
    while len(answers) < expect:
        msg = bus.recv(1.0)
        assert msg is not None, "no answer from the server"
        if msg.arbitration_id == RX:
            answers.append(bytes(msg.data))
    return answers


def test_scripted_block_download_crc_error_aborts(pair: Pair) -> None:
    data = b"\x01\x02\x03\x04\x05\x06\x07\x08"
    with pair.raw_bus() as bus:
        assert exchange(bus, b"\xc6\x10\x20\x00" + struct.pack("<L", 8)) == [
            b"\xa4\x10\x20\x00\x7f\x00\x00\x00"
        ]
        bus.send(can.Message(arbitration_id=TX, data=b"\x01" + data[:7], is_extended_id=False))
        assert exchange(bus, b"\x82" + data[7:]) == [b"\xa2\x02\x7f\x00\x00\x00\x00\x00"]
        good = canopen.sdo.SdoServer.crc_cls()
        good.process(data)
        bad_crc = struct.pack("<H", good.final() ^ 0x0001)
        assert exchange(bus, bytes([0xC1 | 6 << 2]) + bad_crc) == [
            b"\x80\x10\x20\x00\x04\x00\x04\x05"
        ]
    assert "table" not in pair.store


def test_scripted_block_download_out_of_order_segment_is_retransmitted(pair: Pair) -> None:
    data = bytes(range(1, 22))  # 3 segments
    with pair.raw_bus() as bus:
        exchange(bus, b"\xc6\x10\x20\x00" + struct.pack("<L", 21))
        bus.send(can.Message(arbitration_id=TX, data=b"\x01" + data[0:7], is_extended_id=False))
        # segment 2 lost: 3 (the last) arrives out of order, the server acknowledges 1
        assert exchange(bus, b"\x83" + data[14:21]) == [b"\xa2\x01\x7f\x00\x00\x00\x00\x00"]
        # the client retransmits from segment 2, numbering from 1 again
        bus.send(can.Message(arbitration_id=TX, data=b"\x01" + data[7:14], is_extended_id=False))
        assert exchange(bus, b"\x82" + data[14:21]) == [b"\xa2\x02\x7f\x00\x00\x00\x00\x00"]
        crc = canopen.sdo.SdoServer.crc_cls()
        crc.process(data)
        assert exchange(bus, b"\xc1" + struct.pack("<H", crc.final())) == [b"\xa1" + bytes(7)]
    assert pair.store["table"] == data


def test_scripted_block_upload_with_retransmission_and_crc(pair: Pair) -> None:
    data = bytes(range(100, 120))  # 20 bytes: 3 segments, 1 unused byte in the last
    pair.store["record"] = data
    with pair.raw_bus() as bus:
        answer = exchange(bus, b"\xa4\x21\x20\x00\x03\x00")
        assert answer == [b"\xc6\x21\x20\x00" + struct.pack("<L", 20)]
        segments = exchange(bus, b"\xa3", expect=3)
        assert segments == [b"\x01" + data[0:7], b"\x02" + data[7:14], b"\x83" + data[14:] + b"\0"]
        # the client lost segment 2: acknowledges 1 and asks for blocks of 2
        assert exchange(bus, b"\xa2\x01\x02", expect=2) == [
            b"\x01" + data[7:14],
            b"\x82" + data[14:] + b"\0",
        ]
        crc = canopen.sdo.SdoServer.crc_cls()
        crc.process(data)
        end = exchange(bus, b"\xa2\x02\x02")
        assert end == [bytes([0xC1 | 1 << 2]) + struct.pack("<H", crc.final()) + bytes(5)]
        bus.send(can.Message(arbitration_id=TX, data=b"\xa1" + bytes(7), is_extended_id=False))
        # the transfer is over: a new request is answered normally
        assert exchange(bus, b"\x40\x00\x10\x00") == [b"\x43\x00\x10\x00\x92\x01\x02\x00"]


def test_scripted_block_upload_rejects_bad_block_size(pair: Pair) -> None:
    pair.store["record"] = b"12345678"
    with pair.raw_bus() as bus:
        assert exchange(bus, b"\xa4\x21\x20\x00\x80\x00") == [b"\x80\x21\x20\x00\x02\x00\x04\x05"]
        assert exchange(bus, b"\xa4\x21\x20\x00\x00\x00") == [b"\x80\x21\x20\x00\x02\x00\x04\x05"]


def test_scripted_block_upload_protocol_switch(pair: Pair) -> None:
    pair.store["record"] = b"\x0a\x0b\x0c"
    with pair.raw_bus() as bus:
        # pst = 4 >= 3 bytes: the server answers with an expedited upload instead
        assert exchange(bus, b"\xa4\x21\x20\x00\x7f\x04") == [b"\x47\x21\x20\x00\x0a\x0b\x0c\x00"]


# ------------------------------------------------------------------ with canopen's client
class CorruptingSend:
    """Wraps a bus' send: flips one bit of the n-th block segment, or drops it."""

    def __init__(self, bus: can.BusABC, nth: int, drop: bool = False) -> None:
        self.send = bus.send
        self.nth = nth
        self.drop = drop
        self.count = 0
        self.armed = False

    def __call__(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == TX and self.armed:
            self.count += 1
            if self.count == self.nth:
                if self.drop:
                    return
                data = bytearray(msg.data)
                data[3] ^= 0x10
                msg = can.Message(arbitration_id=TX, data=data, is_extended_id=False)
        if msg.arbitration_id == TX and msg.data[0] & 0xE0 == 0xC0 and not self.armed:
            self.armed = True  # the initiate request; segments follow
            self.count = 0
            self.send(msg, timeout)
            return
        self.send(msg, timeout)


def test_corrupted_segment_gives_crc_abort(pair: Pair, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(pair.client_net.bus, "send", CorruptingSend(pair.client_net.bus, nth=200))
    with pytest.raises(SdoAbortedError) as err:
        block_download(pair, payload(3000))
    assert err.value.code == 0x05040004
    assert "table" not in pair.store


def test_lost_download_segment_is_retransmitted(
    pair: Pair, monkeypatch: pytest.MonkeyPatch
) -> None:
    dropper = CorruptingSend(pair.client_net.bus, nth=5, drop=True)
    monkeypatch.setattr(pair.client_net.bus, "send", dropper)
    data = payload(3000)
    counter = block_download(pair, data)
    assert pair.store["table"] == data
    acks = [bytes(m.data[:2]) for m in counter.frames if m.data[0] == 0xA2]
    assert acks[0] == b"\xa2\x04"  # segments 1..4 received, 5 lost


def test_lost_upload_segment_is_retransmitted(pair: Pair, monkeypatch: pytest.MonkeyPatch) -> None:
    pair.store["record"] = data = payload(3000)
    real_recv = pair.client_net.bus.recv
    dropped: list[can.Message] = []

    def lossy_recv(timeout: float | None = None) -> can.Message | None:
        msg = real_recv(timeout)
        if msg is not None and msg.arbitration_id == RX and msg.data[0] == 10 and not dropped:
            dropped.append(msg)  # segment 10 of the first block
            return None
        return msg

    monkeypatch.setattr(pair.client_net.bus, "recv", lossy_recv)
    back, counter = block_upload(pair)
    assert back == data
    acks = [bytes(m.data[:3]) for m in counter.frames if m.data[0] == 0xA2]
    assert dropped
    assert acks[0] == b"\xa2\x09\x7f"


# ------------------------------------------------------------------ aborts
@pytest.mark.parametrize(
    ("index", "subindex", "code"),
    [(0x5000, 0, 0x06020000), (0x2000, 9, 0x06090011), (0x6041, 1, 0x06090011)],
    ids=["no-object", "no-subindex-record", "no-subindex-var"],
)
def test_missing_object_aborts(pair: Pair, index: int, subindex: int, code: int) -> None:
    with pytest.raises(SdoAbortedError) as err:
        pair.remote.sdo.upload(index, subindex)
    assert err.value.code == code
    with pytest.raises(SdoAbortedError) as err:
        pair.remote.sdo.download(index, subindex, b"\x00\x00")
    assert err.value.code == code
    with pytest.raises(SdoAbortedError) as err:
        block_upload(pair, index, subindex)
    assert err.value.code == code


def test_write_to_read_only_is_refused_before_any_segment(pair: Pair) -> None:
    # expedited
    pair.drain()
    with pytest.raises(SdoAbortedError) as err:
        pair.remote.sdo.download(0x6041, 0, b"\x00\x00")
    assert err.value.code == 0x06010002
    assert len(pair.drain().frames) == 2
    # segmented
    with pytest.raises(SdoAbortedError) as err:
        pair.remote.sdo.download(0x1008, 0, b"a longer device name")
    assert err.value.code == 0x06010002
    frames = pair.drain().frames
    assert [f.data[0] for f in frames] == [0x21, 0x80]  # initiate, abort: no segment
    # block
    with pytest.raises(SdoAbortedError) as err:
        block_download(pair, payload(100), index=0x2021)
    assert err.value.code == 0x06010002
    frames = pair.drain().frames
    assert [f.data[0] for f in frames] == [0xC6, 0x80]


def test_write_to_missing_object_is_refused_at_initiate(pair: Pair) -> None:
    pair.drain()
    with pytest.raises(SdoAbortedError) as err:
        block_download(pair, payload(100), index=0x5000)
    assert err.value.code == 0x06020000
    assert [f.data[0] for f in pair.drain().frames] == [0xC6, 0x80]


@pytest.mark.parametrize(
    ("index", "subindex", "fmt", "value", "code"),
    [
        (0x2000, 1, "<f", 2e6, 0x06090031),
        (0x2000, 1, "<f", -0.5, 0x06090032),
        (0x2001, 1, "<f", -2e9, 0x06090032),
        (0x2001, 5, "<f", 101.0, 0x06090031),
        (0x2000, 2, "<f", float("nan"), 0x06090030),
        (0x2011, 1, "<B", 2, 0x06090031),
        (0x2020, 3, "<B", 0, 0x06090032),
        (0x2020, 2, "<L", 0, 0x06090032),
        (0x2020, 2, "<L", 200_001, 0x06090031),
    ],
    ids=lambda v: f"{v:#x}" if isinstance(v, int) else str(v),
)
def test_out_of_range_write_aborts(
    pair: Pair, index: int, subindex: int, fmt: str, value: float, code: int
) -> None:
    with pytest.raises(SdoAbortedError) as err:
        pair.remote.sdo.download(index, subindex, struct.pack(fmt, value))
    assert err.value.code == code


def test_in_range_write_and_wrong_length(pair: Pair) -> None:
    pair.remote.sdo.download(0x2000, 1, struct.pack("<f", 1e6))
    assert struct.unpack("<f", pair.remote.sdo.upload(0x2000, 1))[0] == 1e6
    with pytest.raises(SdoAbortedError) as err:
        pair.remote.sdo.download(0x2000, 1, b"\x00\x00")
    assert err.value.code == 0x06070010


def test_download_check_hook_refuses_at_initiate(pair: Pair) -> None:
    def too_long(index: int, subindex: int, size: int | None) -> None:
        if index == 0x2010 and size is not None and size > 1000:
            raise SdoAbortedError(0x05040005)

    pair.local.sdo.download_checks.append(too_long)
    pair.drain()
    with pytest.raises(SdoAbortedError) as err:
        block_download(pair, payload(1001))
    assert err.value.code == 0x05040005
    assert [f.data[0] for f in pair.drain().frames] == [0xC6, 0x80]
    block_download(pair, payload(1000))
    assert pair.store["table"] == payload(1000)
