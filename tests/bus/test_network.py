"""Opening a bus: a TCP-borne interface leaves Nagle's algorithm off."""

from __future__ import annotations

import socket

from canfftune.bus.network import BusConfig, open_bus
from canfftune_sim.serve import RemoteHub


def _nodelay(sock: socket.socket) -> bool:
    return sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) != 0


def test_a_remote_bus_sends_each_frame_at_once() -> None:
    hub = RemoteHub(0, virtual_channel="test-network-nodelay")
    try:
        bus = open_bus(BusConfig("remote", hub.address.channel))
        try:
            assert _nodelay(bus.socket)  # type: ignore[attr-defined]
        finally:
            bus.shutdown()
    finally:
        hub.close()
