"""The guest network refuses, before anything reaches the bus, every frame addressed to a node
that is not its drive (canopen's own NMT calls included), logs what it sends, and listens."""

from __future__ import annotations

import uuid

import can
import canopen
import pytest

from canfftune.bus.guest import GuestNetwork, cyclic_task_ends_with_process, refusal
from canfftune.bus.watch import BusWatch, watch_of
from canfftune.errors import BusError

DRIVES = frozenset({1})


@pytest.mark.parametrize(
    "cob,data,remote,why",
    [
        (0x000, bytes([0x01, 1]), False, None),
        (0x000, bytes([0x01, 0]), False, "NMT command 0x01 to all nodes (broadcast)"),
        (0x000, bytes([0x81, 5]), False, "NMT command 0x81 to node 5"),
        (0x601, bytes(8), False, None),
        (0x605, bytes(8), False, "SDO request to node 5 (0x605)"),
        (0x701, b"", True, None),
        (0x702, b"", True, "node guarding to node 2 (0x702)"),
        (0x77F, b"\x05", False, None),
        (0x705, b"\x05", False, "a heartbeat as node 5 (0x705)"),
        (0x581, bytes(8), False, "0x581 (an SDO answer or EMCY of node 1)"),
        (0x0FF, bytes(8), False, "0x0FF (an SDO answer or EMCY of node 127)"),
        (0x080, b"", False, None),  # SYNC names no node
        (0x201, bytes(4), False, None),  # a PDO names no node
    ],
)
def test_refusal(cob, data, remote, why):
    got = refusal(cob, data, remote, DRIVES, 127)
    assert (got is None) if why is None else got.startswith(why), got


@pytest.fixture
def pair():
    channel = f"guest-{uuid.uuid4().hex[:8]}"
    mine = can.Bus(interface="virtual", channel=channel)
    other = can.Bus(interface="virtual", channel=channel)
    net = GuestNetwork(mine, DRIVES, 127, BusWatch(DRIVES, 127))
    net.connect()
    yield net, other
    net.disconnect()
    other.shutdown()


def test_canopen_nmt_goes_to_the_drive_and_never_to_all(pair):
    net, other = pair
    node = net.add_node(canopen.RemoteNode(1, canopen.ObjectDictionary()))
    node.nmt.state = "OPERATIONAL"
    msg = other.recv(1.0)
    assert (msg.arbitration_id, bytes(msg.data)) == (0x000, bytes([0x01, 1]))
    with pytest.raises(BusError, match="to all nodes"):
        net.nmt.state = "OPERATIONAL"  # canopen's broadcast NMT master (node 0)
    with pytest.raises(BusError, match="SDO request to node 5"):
        net.add_node(canopen.RemoteNode(5, canopen.ObjectDictionary())).sdo.upload(0x1000, 0)
    assert other.recv(0.05) is None  # nothing of that reached the bus


def test_the_heartbeat_task_and_the_watch(pair):
    net, _ = pair
    assert cyclic_task_ends_with_process(net.bus)
    assert watch_of(net) is net.watch and watch_of(canopen.Network()).alarm() is None
