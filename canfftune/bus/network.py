"""The CAN bus and the CANopen network: python-can / canopen set-up and teardown.

Knows nothing of drives. The network counts every frame it sends and receives
(:class:`~.meter.MeteredNetwork`: ``net.meter.use(bitrate)``). Interface, channel and bitrate
follow python-can's conventions: any left out (None) come from python-can's configuration file
and ``CAN_INTERFACE`` / ``CAN_CHANNEL`` / ``CAN_BITRATE`` environment variables
(``can.util.load_config``).
"""

from __future__ import annotations

import contextlib
import errno
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from ..errors import BusError, BusSetupError
from .clock import MONOTONIC, Clock

if TYPE_CHECKING:  # python-can and canopen load when a bus opens, not for --help
    import can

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
        import can

        try:
            rate = can.util.load_config(config=self.kwargs()).get("bitrate")
        except (can.CanError, ValueError, TypeError):
            return None
        return int(rate) if isinstance(rate, int | float) and rate > 0 else None

    def describe(self) -> str:
        """``interface:channel`` as python-can resolves them."""
        cfg = resolve(self)
        return f"{cfg.get('interface')}:{cfg.get('channel')}"


#: how to give an interface, for the error that says none was given
_HOW = (
    "pass --interface (e.g. socketcan, pcan, remote, virtual), set CAN_INTERFACE, or "
    "name one in python-can's configuration file (~/.canrc)"
)
#: interfaces that cannot open without a channel, and an example of one
_CHANNEL_EXAMPLES = {
    "remote": "127.0.0.1:54701",
    "socketcan": "can0 or vcan0",
    "socketcand": "can0",
    "slcan": "/dev/ttyACM0",
    "serial": "/dev/ttyUSB0",
}


def resolve(cfg: BusConfig) -> dict[str, Any]:
    """python-can's configuration (file, ``CAN_*`` environment) under the flags ``cfg`` gives;
    BusSetupError (a usage error: exit 2) when it names no interface or an interface without
    the channel it needs, BusError when python-can does not know the interface."""
    import can

    try:
        conf: dict[str, Any] = dict(can.util.load_config(config=cfg.kwargs()))
    except can.CanInterfaceNotImplementedError as err:
        if cfg.interface is None and "None" in str(err):
            raise BusSetupError(f"no CAN interface given: {_HOW}") from err
        raise BusError(
            f"CAN interface {cfg.interface or '(configured)'!r} is not available ({err}); "
            "install its driver/python package or choose another --interface"
        ) from err
    except (ValueError, TypeError) as err:
        raise BusSetupError(f"python-can's configuration cannot be used ({err})") from err
    interface, channel = conf.get("interface"), conf.get("channel")
    example = _CHANNEL_EXAMPLES.get(str(interface))
    if example is not None and channel is None:
        raise BusSetupError(
            f"CAN interface {interface} needs a channel: pass --channel (e.g. {example}) or "
            "set CAN_CHANNEL"
        )
    if interface == "remote" and (not isinstance(channel, str) or ":" not in channel):
        raise BusSetupError(
            f"CAN interface remote needs --channel HOST:PORT (e.g. 127.0.0.1:54701), "
            f"not {channel!r}"
        )
    return conf


def _open_failure(conf: dict[str, Any], err: Exception) -> BusError:
    """What to say when an interface's constructor failed (it raises what it likes)."""
    where = f"{conf.get('interface')}:{conf.get('channel')}"
    no = getattr(err, "errno", None)
    if conf.get("interface") == "socketcan" and no == errno.EAFNOSUPPORT:
        return BusError(
            f"cannot open CAN bus {where}: the kernel has no SocketCAN here ({err}); load it "
            "(modprobe can_raw vcan) and make sure the channel exists (for a virtual one: "
            "ip link add dev vcan0 type vcan && ip link set up vcan0)"
        )
    if conf.get("interface") == "socketcan" and no == errno.ENODEV:
        return BusError(
            f"cannot open CAN bus {where}: no such network device ({err}); for a virtual one: "
            f"ip link add dev {conf.get('channel')} type vcan && ip link set up "
            f"{conf.get('channel')}"
        )
    return BusError(
        f"cannot open CAN bus {where} ({type(err).__name__}: {err}); check "
        "--interface/--channel/--bitrate"
    )


def no_delay(bus: can.BusABC) -> can.BusABC:
    """``bus`` with Nagle's algorithm off where it is a TCP connection (python-can-remote's
    websocket does not turn it off): a CAN frame is a small write, which Nagle holds back while
    an earlier one is unacknowledged, so setpoints would leave late and in bunches."""
    sock = getattr(bus, "socket", None)
    if isinstance(sock, socket.socket) and sock.family in (socket.AF_INET, socket.AF_INET6):
        with contextlib.suppress(OSError):  # a socket that refuses works, only slower
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return bus


def open_bus(cfg: BusConfig) -> can.BusABC:
    """Open a python-can bus; every failure becomes one BusError naming interface and channel
    (BusSetupError, a usage error, when no usable interface or channel is given)."""
    import can

    conf = resolve(cfg)
    try:
        return no_delay(can.Bus(**cfg.kwargs()))
    except can.CanInterfaceNotImplementedError as err:
        raise BusError(
            f"CAN interface {conf.get('interface')!r} is not available ({err}); install its "
            "driver/python package or choose another --interface"
        ) from err
    except Exception as err:  # an interface's constructor raises what it likes
        raise _open_failure(conf, err) from err


@contextmanager
def network(cfg: BusConfig, clock: Clock = MONOTONIC) -> Iterator[MeteredNetwork]:
    """A connected canopen.Network over a new python-can bus that counts its frames (periodic
    ones timed on ``clock``), always disconnected on exit."""
    from .meter import MeteredNetwork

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
