"""The CAN bus and the CANopen network: python-can / canopen set-up and teardown.

Knows nothing of drives. The network counts every frame it sends and receives
(:class:`~.meter.MeteredNetwork`: ``net.meter.use(bitrate)``). Interface, channel and bitrate
follow python-can's conventions: any left out (None) come from python-can's configuration file
and ``CAN_INTERFACE`` / ``CAN_CHANNEL`` / ``CAN_BITRATE`` environment variables
(``can.util.load_config``).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import can

from ..errors import BusError
from .clock import MONOTONIC, Clock
from .meter import MeteredNetwork

#: how long the receive thread blocks per call [s]: a disconnect (also after Ctrl-C) waits at most
#: this long for it
NOTIFIER_CYCLE_S = 0.1


@dataclass(frozen=True)
class BusConfig:
    """Which bus to open; None means "python-can's configured default"."""

    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    #: the tool's own frames come back from the wire (the CSP path times its SYNCs and setpoints
    #: by them); interfaces that cannot are used without
    receive_own_messages: bool = False

    def kwargs(self) -> dict[str, Any]:
        """The keyword arguments of ``can.Bus`` (only those given)."""
        kw: dict[str, Any] = {}
        if self.receive_own_messages:
            kw["receive_own_messages"] = True
        if self.interface is not None:
            kw["interface"] = self.interface
        if self.channel is not None:
            kw["channel"] = self.channel
        if self.bitrate is not None:
            kw["bitrate"] = self.bitrate
        return kw

    def resolved_bitrate(self) -> int | None:
        """The bit rate [bit/s]: given, or python-can's configuration's; None if neither."""
        if self.bitrate is not None:
            return self.bitrate
        try:
            rate = can.util.load_config(config=self.kwargs()).get("bitrate")
        except (can.CanError, ValueError, TypeError):
            return None
        return int(rate) if isinstance(rate, int | float) and rate > 0 else None

    def describe(self) -> str:
        """``interface:channel`` as python-can resolves them."""
        cfg = can.util.load_config(config=self.kwargs())
        return f"{cfg.get('interface')}:{cfg.get('channel')}"


def open_bus(cfg: BusConfig) -> can.BusABC:
    """Open a python-can bus; every failure becomes one BusError naming interface and channel."""
    try:
        return can.Bus(**cfg.kwargs())
    except can.CanInterfaceNotImplementedError as err:
        raise BusError(
            f"CAN interface {cfg.interface!r} is not available ({err}); install its "
            "driver/python package or choose another --interface"
        ) from err
    except Exception as err:  # an interface's constructor raises what it likes
        raise BusError(
            f"cannot open CAN bus {cfg.interface or '(configured)'}:"
            f"{cfg.channel or '(configured)'} ({type(err).__name__}: {err}); check "
            "--interface/--channel/--bitrate"
        ) from err


@contextmanager
def network(cfg: BusConfig, clock: Clock = MONOTONIC) -> Iterator[MeteredNetwork]:
    """A connected canopen.Network over a new python-can bus that counts its frames (periodic
    ones timed on ``clock``), always disconnected on exit."""
    bus = open_bus(cfg)
    net = MeteredNetwork(bus, clock)
    net.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
    try:
        net.connect()  # already has a bus: starts the notifier
    except Exception as err:
        bus.shutdown()
        raise BusError(f"cannot start the CANopen network on {cfg.describe()} ({err})") from err
    try:
        yield net
    finally:
        net.disconnect()
