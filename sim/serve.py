"""Serve a simulated drive on a CAN bus until interrupted (what ``canfftune sim`` runs).

The drive runs on a realtime :class:`~canfftune_sim.world.World` (its own bit-timed wire, its
loop at Fs on the wall clock) bridged to the external python-can bus by
:meth:`~canfftune_sim.world.World.gateway`. Before it joins a bus that is already served (a
python-can-remote hub that answers, a SocketCAN or virtual channel) it asks node ``node_id`` for
0x1000 and refuses (:class:`NodeIdInUse`) if anyone answers: two drives with one node id on one
bus would answer every request twice.

- ``interface="virtual"``: python-can's in-process virtual bus (tests, one process);
- ``interface="socketcan", channel="vcan0"``: a Linux virtual (or real) CAN interface, reachable
  from any process on the host;
- ``interface="remote"`` (python-can-remote, ``can_remote``): a websocket hub, ``channel`` =
  ``"host:port"`` or ``"ws://host:port/"`` (default ``127.0.0.1:54701``). If no hub answers there
  and the host is this machine, :func:`serve` starts one, bound to 127.0.0.1 only, whose clients
  are adapters on the drive's simulated wire (:class:`RemoteHub`: no gateway; the periodic
  frames a client asks for are timed by the world, as a real adapter's). A non-local host that
  does not answer is an error (the sim never binds a public address).
"""

from __future__ import annotations

import gc
import logging
import os
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import can

from .config import load_sim_config
from .csp import SimCspDrive
from .options import DriveOptions
from .session import INTERFACE
from .wallclock import wall_minus_monotonic
from .world import World

logger = logging.getLogger(__name__)

#: the interpreter's thread switch interval while serving [s]
SWITCH_INTERVAL_S = 2e-4

#: python-can-remote's default port
REMOTE_DEFAULT_PORT = 54701
_LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")


@dataclass(frozen=True)
class RemoteAddress:
    """Where a python-can-remote hub listens."""

    host: str
    port: int

    @property
    def channel(self) -> str:
        """The channel string for ``can.Bus(interface="remote", channel=...)``."""
        return f"ws://{self.host}:{self.port}/"

    @property
    def is_local(self) -> bool:
        return self.host in _LOCAL_HOSTS


def parse_remote_channel(channel: str | None) -> RemoteAddress:
    """``"host:port"``, ``"ws://host:port/"`` or ``None`` (127.0.0.1:54701) as an address.

    Port 0 asks for a hub on any free port (it is reported through ``serve(on_ready=...)``).
    """
    if not channel:
        return RemoteAddress("127.0.0.1", REMOTE_DEFAULT_PORT)
    url = urlsplit(channel if "://" in channel else f"ws://{channel}")
    if url.scheme not in ("ws", "wss") or not url.hostname:
        raise ValueError(f"remote channel (={channel!r}) must be 'host:port' or 'ws://host:port/'")
    port = REMOTE_DEFAULT_PORT if url.port is None else url.port  # 0: any free port (hub)
    return RemoteAddress(url.hostname, port)


def remote_reachable(address: RemoteAddress, timeout_s: float = 0.5) -> bool:
    """True if something accepts TCP connections at ``address``."""
    if address.port == 0:
        return False
    try:
        with socket.create_connection((address.host, address.port), timeout=timeout_s):
            return True
    except OSError:
        return False


#: the served world's lag behind the wall clock with a hub of its own [s] (``World.lag_s``): a
#: frame the hub's thread reads up to this late still enters the wire when it reached the
#: machine (measured here at normal priority: read p99 1.3-2.5 ms, max 4-32 ms after the
#: kernel received it); what the drive sends reaches the clients this much later
HUB_LAG_S = 0.010
#: Linux' SO_TIMESTAMPNS / SCM_TIMESTAMPNS (Python names neither)
_SO_TIMESTAMPNS = 35
_ARRIVAL = threading.local()


def _arrival() -> tuple[float, bool] | None:
    """When the frame the calling hub thread is handing over reached this machine [s,
    :func:`time.monotonic`]: the kernel's timestamp of the last bytes it read, and whether that
    is exact (nothing was waiting behind them: else the kernel may have merged later bytes into
    their segment, whose stamp is the latest part's); None if none."""
    t = getattr(_ARRIVAL, "t", None)
    _ARRIVAL.t = None
    return None if t is None else (t, bool(getattr(_ARRIVAL, "exact", True)))


class _StampedSocket:
    """A client connection of the hub whose reads note the kernel's receive timestamp of the
    bytes (in the reading thread, for :func:`_arrival`); everything else is the socket's."""

    def __init__(self, sock: socket.socket) -> None:
        self._sock = sock
        sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        # a frame is a small write: Nagle would hold it while an earlier one is unacknowledged
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._sock, name)

    def recv_into(self, buf: Any, nbytes: int = 0, flags: int = 0) -> int:
        view = memoryview(buf)
        n, ancillary, _, _ = self._sock.recvmsg_into([view[: nbytes or len(view)]], 64, flags)
        for level, kind, data in ancillary:
            if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(data) >= 16:
                sec, nsec = struct.unpack("qq", data[:16])  # CLOCK_REALTIME
                _ARRIVAL.t = sec + nsec * 1e-9 - wall_minus_monotonic()
        try:
            _ARRIVAL.exact = not self._sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            _ARRIVAL.exact = True  # nothing behind these bytes
        return int(n)


def _stamping_handler(base: Any) -> Any:
    """python-can-remote's request handler with :class:`_StampedSocket` connections."""

    class StampingHandler(base):
        def setup(self) -> None:
            me: Any = self  # socketserver's handler: ``request`` is the connection
            me.request = _StampedSocket(me.request)
            super().setup()

    return StampingHandler


class RemoteHub:
    """A python-can-remote server on 127.0.0.1.

    :param port: TCP port to listen on (127.0.0.1 only; 0: any free port).
    :param virtual_channel: Without ``world``: the in-process virtual channel the clients share
        (a plain hub, as ``python -m can_remote`` runs one).
    :param world: The realtime :class:`~canfftune_sim.world.World` whose wire the clients are
        on: each client's bus is an adapter on the simulated wire
        (:class:`~canfftune_sim.canbus.HostBus`, frames stamped on :func:`time.time`), so the
        periodic frames a client asks for (``bus.send_periodic``; python-can-remote runs them in
        the server) are timed by the world at exact deadlines and enter the bit-timed wire like
        any frame, as a real adapter or SocketCAN's broadcast manager times them, not by a
        Python thread; stop and new data work as python-can-remote asks. No virtual bus, no
        gateway thread between the clients and the drive.
    """

    def __init__(
        self, port: int, virtual_channel: str | None = None, world: World | None = None
    ) -> None:
        from can_remote import RemoteServer

        config: dict[str, Any]
        if world is not None:
            if world.mode != "realtime":
                raise ValueError("a hub on a simulated wire needs a realtime world")
            self.virtual_channel = None
            config = {
                "interface": INTERFACE,
                "channel": world.channel,
                "wall_timestamps": True,
                "arrival": _arrival if sys.platform == "linux" else None,
            }
        else:
            self.virtual_channel = virtual_channel or f"canfftune-sim-remote-{port}"
            config = {"interface": "virtual", "channel": self.virtual_channel}
        self.server = RemoteServer(host="127.0.0.1", port=port, **config)
        if world is not None and sys.platform == "linux":
            self.server.RequestHandlerClass = _stamping_handler(self.server.RequestHandlerClass)
        self.address = RemoteAddress("127.0.0.1", self.server.server_address[1])
        self._thread = threading.Thread(
            target=self.server.serve_forever, name="canfftune-sim-remote-hub", daemon=True
        )
        self._thread.start()
        logger.info("python-can-remote hub on %s", self.address.channel)

    def close(self) -> None:
        """Stop accepting clients, close the listening socket and tell every connected client
        that the hub goes (their threads end when the client answers, or the process exits)."""
        self.server.shutdown()
        self.server.server_close()
        self._thread.join()
        for client in list(self.server.clients):
            client.running = False
            try:
                client.close()
            except OSError:
                pass  # the client is gone already


def open_bus(
    interface: str, channel: str | None, bitrate: int | None = None, world: World | None = None
) -> tuple[can.BusABC | None, RemoteHub | None]:
    """The bus the drive serves on, and the hub started for it (``interface="remote"`` only).

    With ``world`` (realtime) a hub started here puts its clients on the world's wire
    (:class:`RemoteHub`) and there is no bus: ``(None, hub)``. Without, the hub's clients share
    a virtual bus with the returned one.
    """
    kwargs: dict[str, Any] = {}
    if bitrate is not None:
        kwargs["bitrate"] = bitrate
    if interface != "remote":
        return can.Bus(interface=interface, channel=channel, **kwargs), None
    address = parse_remote_channel(channel)
    if remote_reachable(address):
        logger.info("Joining the python-can-remote hub on %s", address.channel)
        try:
            return can.Bus(interface="remote", channel=address.channel, **kwargs), None
        except Exception as err:  # can_remote raises AssertionError for a non-hub answer
            raise ConnectionError(
                f"{address.channel} answers, but not as a python-can-remote hub "
                f"({type(err).__name__}: {err})"
            ) from err
    if not address.is_local:
        raise ConnectionError(
            f"no python-can-remote server at {address.channel}; the sim starts one only on "
            "this machine (channel 127.0.0.1:<port>)"
        )
    if world is not None:
        return None, RemoteHub(address.port, world=world)
    hub = RemoteHub(address.port)
    try:
        bus = can.Bus(interface="virtual", channel=hub.virtual_channel)
    except Exception:
        hub.close()
        raise
    return bus, hub


def realtime_priority(priority: int) -> bool:
    """Run the calling thread, and the threads it starts from now on, under the real-time
    scheduler (``SCHED_RR`` at ``priority``, 1-99): a busy machine then no longer delays the
    served drive's threads by its time slices (a real drive is hardware of its own). Linux with
    the permission only; False (and a warning) where it is not allowed."""
    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(priority))
    except (AttributeError, OSError, ValueError) as err:  # not Linux, or not permitted
        logger.warning(
            "real-time priority %d not set (%s): serving at normal priority", priority, err
        )
        return False
    return True


class NodeIdInUse(OSError):
    """A node with the simulated drive's id already answers on the bus."""


def probe_node(bus: can.BusABC, node_id: int, timeout_s: float = 0.3, tries: int = 2) -> bool:
    """True if a node answers an SDO read of 0x1000 at ``node_id`` on ``bus`` (real time)."""
    request = bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0])
    for _ in range(tries):
        bus.send(can.Message(arbitration_id=0x600 + node_id, data=request, is_extended_id=False))
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            msg = bus.recv(left)
            if msg is not None and msg.arbitration_id == 0x580 + node_id:
                return True
    return False


def _refuse_duplicate(bus: can.BusABC, node_id: int, where: str) -> None:
    if probe_node(bus, node_id):
        raise NodeIdInUse(
            f"{where} already has a node {node_id} that answers (another `canfftune sim` or a "
            "drive): stop it, or serve on another channel/port"
        )


def serve(
    profile_path: str | Path,
    interface: str,
    channel: str | None,
    bitrate: int | None = None,
    realtime: bool = True,
    *,
    seed: int | None = None,
    options: DriveOptions | None = None,
    stop: threading.Event | None = None,
    on_ready: Callable[[str], None] | None = None,
    rt_priority: int | None = None,
) -> None:
    """Serve the simulated drive of ``profile_path`` until KeyboardInterrupt (or ``stop``).

    :param profile_path: Profile TOML with a ``[sim]`` table.
    :param interface: python-can interface: ``"virtual"``, ``"socketcan"``, ``"remote"``, ...
    :param channel: Its channel (``"vcan0"``, ``"127.0.0.1:54701"``, a virtual channel name).
    :param bitrate: Bit rate [bit/s] of the simulated wire (default 1 Mbit/s), also passed to
        interfaces that need one.
    :param realtime: Kept for callers: a served drive always runs on the wall clock.
    :param seed: Seed of the simulated noise (``None``: the profile's ``[sim] seed``).
    :param options: The drive's behaviours (default: the realistic free-running drive).
    :param stop: Set it to stop serving (from another thread).
    :param on_ready: Called once, with a one-line description, when the drive is on the bus.
    :param rt_priority: Serve under the real-time scheduler at this priority
        (:func:`realtime_priority`; default: normal priority).

    Every object that exists once the drive is on the bus is frozen for Python's garbage
    collector (:func:`gc.freeze`): a full collection of the set-up's objects holds every thread
    of the process for 15-30 ms (measured here), a stall no drive has.

    Raises :class:`NodeIdInUse` if the bus already has a node with the drive's id.
    """
    config = load_sim_config(profile_path)
    stop = stop or threading.Event()
    # the world thread computes the drive's loop; the hub's threads pass frames: a short GIL
    # switch interval keeps frames from waiting behind a batch of loop ticks (a real drive has
    # no such coupling)
    switch_interval = sys.getswitchinterval()  # restored on return (a process-wide setting)
    sys.setswitchinterval(min(switch_interval, SWITCH_INTERVAL_S))
    if rt_priority is not None:
        realtime_priority(rt_priority)
    lag = HUB_LAG_S if interface == "remote" else 0.0
    world = World("realtime", bitrate_bit_s=bitrate or 1_000_000, lag_s=lag)
    bus: can.BusABC | None = None
    hub: RemoteHub | None = None
    drive: SimCspDrive | None = None
    try:
        bus, hub = open_bus(interface, channel, bitrate, world)
        where = hub.address.channel if hub is not None else f"{interface} {channel}"
        if bus is not None:
            if hub is None:
                _refuse_duplicate(bus, config.node_id, where)
            world.gateway(bus)
        drive = SimCspDrive(config, seed=seed, options=options)
        drive.attach(world)
        gc.freeze()
        description = f"simulated drive node {drive.node.id} on {where}"
        logger.info("Serving %s", description)
        if on_ready is not None:
            on_ready(description)
        while not stop.wait(0.2):
            pass
    except KeyboardInterrupt:
        logger.info("Interrupted")
    finally:
        gc.unfreeze()
        sys.setswitchinterval(switch_interval)
        if hub is not None:
            hub.close()
        if drive is not None:
            drive.close()
        world.close()
        if bus is not None:
            bus.shutdown()
