"""The simulated CAN wire: every frame takes its bit time, the lowest identifier wins.

:class:`Wire` serialises frames at the world's bit rate. A frame occupies the wire for
:func:`frame_bits` bits (classical CAN: 47 + 8n bits with an 11-bit identifier, 67 + 8n with a
29-bit one, from the start-of-frame bit through the 3-bit intermission, plus the stuff bits of
the frame as it is actually sent, CRC included). When the wire is free, the heads of all transmit
queues arbitrate and the lowest identifier wins (a base-format frame beats an extended one of
the same base identifier); at the end of its bits the frame reaches every other endpoint, and
the sender too if it asked for its own messages.

Endpoints:

- :class:`NodePort`: a simulated node's side (the world calls ``node.on_frame``);
- :class:`HostBus`: a :class:`can.BusABC` for the tool, with the host timing model's adapter
  latencies and receive loss, and :meth:`HostBus.send_periodic` timed by the world (like
  SocketCAN's broadcast manager). Also the python-can interface ``canfftune_sim``:
  ``can.Bus(interface="canfftune_sim", channel=world.channel)``;
- :class:`Gateway`: a bridge to a real python-can bus (realtime worlds only).
"""

from __future__ import annotations

import collections
import functools
import math
import queue
import re
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import can
from can.broadcastmanager import CyclicSendTaskABC

from .wallclock import wall_minus_monotonic

if TYPE_CHECKING:
    from .world import Node, World

#: bits after the CRC: CRC delimiter, ACK slot, ACK delimiter, 7 end-of-frame, 3 intermission
_TAIL_BITS = 13
_CRC15_POLY = 0x4599


def _crc15_table() -> tuple[int, ...]:
    """CRC-15 of every byte value fed into a zero register (MSB first)."""
    table = []
    for byte in range(256):
        crc = byte << 7
        for _ in range(8):
            crc = ((crc << 1) ^ _CRC15_POLY) if crc & 0x4000 else (crc << 1)
        table.append(crc & 0x7FFF)
    return tuple(table)


_CRC15 = _crc15_table()
#: runs of four or more equal bits: only they can take a stuff bit
_LONG_RUN = re.compile(r"0{4,}|1{4,}")


def _crc15(value: int, nbits: int) -> int:
    """CRC-15 of the ``nbits`` bits of ``value`` (MSB first), a byte at a time (leading zero
    bits leave a zero register at zero, so the bits are padded to whole bytes in front)."""
    crc = 0
    for byte in value.to_bytes((nbits + 7) // 8, "big"):
        crc = ((crc << 8) & 0x7FFF) ^ _CRC15[((crc >> 7) ^ byte) & 0xFF]
    return crc


def _stuff_bits(bits: str) -> int:
    """Stuff bits a transmitter inserts into ``bits`` ("0"/"1"): one after every 5 equal bits,
    and the stuff bit counts towards the next run. A run of L equal bits that a stuff bit of its
    value precedes (carry 1) takes (L + carry) // 5 of them, and hands a carry on when the last
    one falls on its end; a run shorter than 4 can do neither."""
    count, carry, end = 0, 0, -1
    for m in _LONG_RUN.finditer(bits):
        start, stop = m.span()
        total = stop - start + (carry if start == end else 0)
        count += total // 5
        carry = 1 if total % 5 == 0 else 0
        end = stop
    return count


def frame_bits(msg: can.Message) -> int:
    """Bits a classical CAN data or remote frame occupies on the wire, stuffing included (SOF
    through the 3-bit intermission)."""
    if msg.is_fd:
        raise ValueError("CAN FD frames are not simulated")
    n = 0 if msg.is_remote_frame else len(msg.data)
    return _bits(
        msg.arbitration_id,
        msg.is_extended_id,
        msg.is_remote_frame,
        msg.dlc if msg.is_remote_frame else n,
        bytes(msg.data[:n]),
    )


@functools.lru_cache(maxsize=65536)
def _bits(arbitration_id: int, extended: bool, remote: bool, dlc: int, data: bytes) -> int:
    """:func:`frame_bits` of one frame (cached: a stream repeats its frames). The bits from SOF
    through the DLC and the data are one integer (SOF, IDE and r0 are the zero bits among
    them)."""
    rtr = 1 if remote else 0
    if extended:
        ident = arbitration_id & 0x1FFFFFFF
        # SOF, base id, SRR = 1, IDE = 1, extension, RTR, r1, r0
        head = (((((ident >> 18) << 2) | 0b11) << 18 | (ident & 0x3FFFF)) << 3) | (rtr << 2)
        nbits = 39 + 8 * len(data)
    else:
        head = ((arbitration_id & 0x7FF) << 3) | (rtr << 2)  # SOF, id, RTR, IDE, r0
        nbits = 19 + 8 * len(data)
    value = (((head << 4) | dlc) << (8 * len(data))) | int.from_bytes(data, "big")
    value = (value << 15) | _crc15(value, nbits)
    return nbits + 15 + _stuff_bits(format(value, f"0{nbits + 15}b")) + _TAIL_BITS


def _priority(msg: can.Message) -> tuple[int, int, int]:
    """Arbitration order: the identifier as it appears on the wire (lower wins)."""
    if msg.is_extended_id:
        ident = msg.arbitration_id & 0x1FFFFFFF
        return (ident >> 18, 1, ident & 0x3FFFF)
    return (msg.arbitration_id & 0x7FF, 0, 0)


@dataclass
class BusStats:
    """What went over the wire."""

    frames: int = 0
    payload_bytes: int = 0
    bits: int = 0
    busy_s: float = 0.0
    per_id: collections.Counter[int] = field(default_factory=collections.Counter)

    def as_dict(self) -> dict[str, Any]:
        return {
            "frames": self.frames,
            "payload_bytes": self.payload_bytes,
            "bits": self.bits,
            "wire_time_s": self.busy_s,
        }


class Endpoint:
    """Something that sends on and receives from the :class:`Wire`.

    ``tx`` is its transmit queue (the world's thread fills it). ``inbox`` holds frames handed
    over by another thread of a realtime world, each stamped with the time [s,
    :func:`time.monotonic`] it reached the adapter, without waiting for the world's lock: the
    world queues each at that time, in order with its own events (:meth:`admit`), also when its
    thread runs late, so a frame never enters the wire later than it arrived because the world
    was busy (an endpoint with an inbox is in ``World.inboxes``).
    """

    name = "endpoint"
    receive_own = False

    def __init__(self) -> None:
        self.tx: collections.deque[can.Message] = collections.deque()
        self.inbox: collections.deque[tuple[float, can.Message]] = collections.deque()

    def deliver(self, msg: can.Message) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def next_arrival(self) -> float:
        """When the oldest frame not yet on the wire arrived [s], ``inf`` if none."""
        return self.inbox[0][0] if self.inbox else math.inf

    def admit(self) -> None:
        """Queue the oldest arrived frame for the wire (the world, at its arrival time)."""
        self.tx.append(self.inbox.popleft()[1])


class Wire:
    """The shared medium (module docstring). Driven by the :class:`~canfftune_sim.world.World`."""

    def __init__(self, world: World, bitrate_bit_s: int) -> None:
        if not 1000 <= bitrate_bit_s <= 1_000_000:
            raise ValueError(
                f"bitrate_bit_s (={bitrate_bit_s}) must be 1000..1000000 (classical CAN)"
            )
        self.world = world
        self.bitrate_bit_s = int(bitrate_bit_s)
        self.endpoints: list[Endpoint] = []
        self.stats = BusStats()
        self._flight: tuple[can.Message, Endpoint, float] | None = None
        self._log: list[tuple[float, float, int]] | None = None
        self._frames: list[tuple[float, str, can.Message]] | None = None

    def add(self, ep: Endpoint) -> None:
        self.endpoints.append(ep)

    def remove(self, ep: Endpoint) -> None:
        if ep in self.endpoints:
            self.endpoints.remove(ep)
            ep.tx.clear()
            ep.inbox.clear()

    def frame_time_s(self, msg: can.Message) -> float:
        return frame_bits(msg) / self.bitrate_bit_s

    def start_log(self) -> None:
        """Record (start, end, id) of every frame from now on (:meth:`take_log`)."""
        self._log = []

    def take_log(self) -> list[tuple[float, float, int]]:
        log, self._log = self._log or [], None
        return log

    def start_frames(self) -> None:
        """Record every frame from now on with its sender (:meth:`take_frames`)."""
        self._frames = []

    def take_frames(self) -> list[tuple[float, str, can.Message]]:
        """The frames since :meth:`start_frames`: (start of the frame [s], the sending
        endpoint's name, e.g. ``host-0`` or ``drive-1``, the frame); stops recording."""
        frames, self._frames = self._frames or [], None
        return frames

    def busy(self) -> bool:
        """A frame is on the wire or waiting in a transmit queue."""
        return self._flight is not None or any(ep.tx for ep in self.endpoints)

    def next_event_time(self) -> tuple[float, bool]:
        """Time of the wire's next event, and whether it is the end of a frame (a delivery,
        processed before anything else at that instant) rather than the start of one (an
        arbitration, processed after every node has queued what it sends at that instant)."""
        if self._flight is not None:
            return self._flight[2], True
        if any(ep.tx for ep in self.endpoints):
            return self.world.now, False
        return float("inf"), False

    def step(self) -> None:
        """End the frame in flight (deliver it) or start the next one (arbitration)."""
        now = self.world.now
        if self._flight is not None:
            msg, sender, _ = self._flight
            self._flight = None
            for ep in list(self.endpoints):
                if ep is not sender or sender.receive_own:
                    out = can.Message(
                        timestamp=now,
                        arbitration_id=msg.arbitration_id,
                        is_extended_id=msg.is_extended_id,
                        is_remote_frame=msg.is_remote_frame,
                        dlc=msg.dlc,
                        data=bytes(msg.data),
                        channel=msg.channel,
                        is_rx=ep is not sender,
                    )
                    ep.deliver(out)
            return
        heads = [ep for ep in self.endpoints if ep.tx]
        if not heads:
            return
        winner = min(heads, key=lambda ep: _priority(ep.tx[0]))
        msg = winner.tx.popleft()
        bits = frame_bits(msg)
        end = now + bits / self.bitrate_bit_s  # the frame's last bit, intermission included
        self._flight = (msg, winner, end)
        st = self.stats
        st.frames += 1
        st.payload_bytes += 0 if msg.is_remote_frame else len(msg.data)
        st.bits += bits
        st.busy_s += bits / self.bitrate_bit_s
        st.per_id[msg.arbitration_id] += 1
        if self._log is not None:
            self._log.append((now, end, msg.arbitration_id))
        if self._frames is not None:
            self._frames.append((now, winner.name, msg))


class NodePort(Endpoint, can.BusABC):
    """A simulated node's connection to the wire; send() queues the frame at ``World.now``."""

    def __init__(self, world: World, node: Node, name: str) -> None:
        Endpoint.__init__(self)
        self.world, self.node, self.name = world, node, name
        self.channel_info = f"simulated wire ({name})"
        can.BusABC.__init__(self, channel=name)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        with self.world.lock:
            self.tx.append(msg)
            self.world._kick()

    def deliver(self, msg: can.Message) -> None:
        self.node.on_frame(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        raise can.CanOperationError("a simulated node receives through on_frame, not recv")

    def shutdown(self) -> None:
        if not self._is_shutdown:
            super().shutdown()
            self.world.detach(self.node)


class _WorldCyclicTask(CyclicSendTaskABC):
    """A periodic frame sent by the world at exact times (no host jitter)."""

    def __init__(
        self,
        bus: HostBus,
        messages: Sequence[can.Message] | can.Message,
        period: float,
        duration: float | None,
    ) -> None:
        super().__init__(messages, period)
        self.bus = bus
        self._i = 0
        self._stopped = False
        world = bus.world
        self._end = None if duration is None else world.now + duration
        self._next = bus.arrived_at() if world.mode == "realtime" else world.clock.now()
        self._handle = world.schedule(self._next, self._fire)

    def _fire(self) -> None:
        if self._stopped:
            return
        world = self.bus.world
        msg = self.messages[self._i % len(self.messages)]
        self._i += 1
        self.bus._enter_wire(msg)
        self._next += self.period
        if self._end is None or self._next <= self._end:
            self._handle = world.schedule(self._next, self._fire)

    def stop(self) -> None:
        self._stopped = True
        self._handle.cancel()

    def modify_data(self, messages: Sequence[can.Message] | can.Message) -> None:
        self.messages = self._check_and_convert_messages(messages)


class HostBus(Endpoint, can.BusABC):
    """The tool's CAN adapter on a simulated world (also the python-can interface
    ``canfftune_sim``: ``can.Bus(interface="canfftune_sim", channel=world.channel)``).

    :param channel: The world's name (:attr:`World.channel`).
    :param receive_own_messages: Deliver the frames this bus sent back to it, at the end of
        their wire time (as SocketCAN does).
    :param bitrate: If given, must equal the simulated wire's bit rate.
    :param wall_timestamps: Realtime worlds only: received frames carry their wire time on
        :func:`time.time` (python-can's convention for real interfaces) instead of the world's
        :func:`time.monotonic`: for a client in another process (a python-can-remote hub's).
    :param arrival: Realtime worlds: called in ``send()`` (and ``send_periodic()``: its first
        frame is then), when the frame reached this machine
        [s, :func:`time.monotonic`] (e.g. the kernel's receive timestamp of the socket it came
        from; None: now) and whether that is exact or only an upper bound
        (:meth:`arrived_at`). Earlier than now by less than ``World.lag_s``, it is on time.

    ``send()`` stamps the frame at the world's time, adds the host timing model's send latency
    (the adapter) and, in virtual mode, runs the world until the wire is quiet; in a realtime
    world the frame is stamped when ``send()`` is called and enters the wire then (plus the
    latency), whatever the world's thread is doing (:class:`Endpoint`). Received frames
    (and the own ones, with ``receive_own_messages``) carry ``timestamp`` = the end of their
    wire time, in the world's time base (an adapter's hardware timestamp), and reach the host
    after the model's receive latency, in wire order; the model may also drop some (adapter
    receive overflow).
    """

    def __init__(
        self,
        channel: Any = None,
        receive_own_messages: bool = False,
        bitrate: int | None = None,
        wall_timestamps: bool = False,
        arrival: Callable[[], tuple[float, bool] | None] | None = None,
        **kwargs: Any,
    ) -> None:
        from .world import World

        try:
            world = World.lookup(str(channel))
        except KeyError:
            raise can.CanInitializationError(
                f"no simulated CAN bus named {channel!r} is open in this process"
            ) from None
        if bitrate is not None and int(bitrate) != world.wire.bitrate_bit_s:
            raise can.CanInitializationError(
                f"the simulated bus runs at {world.wire.bitrate_bit_s} bit/s, not {bitrate}"
            )
        if wall_timestamps and world.mode != "realtime":
            raise can.CanInitializationError("wall_timestamps need a realtime world")
        Endpoint.__init__(self)
        self.wall_timestamps = bool(wall_timestamps)
        self._arrival = arrival
        self.world = world
        self.name = f"host-{len(world.host_buses)}"
        self.receive_own = bool(receive_own_messages)
        self.channel_info = f"simulated CAN bus {world.channel} at {world.wire.bitrate_bit_s} bit/s"
        self._rx: collections.deque[can.Message] = collections.deque()
        self._cond = threading.Condition()
        self._recv_idle = False
        self._recv_used = False
        #: latest times a frame entered the wire / reached the host (FIFO order)
        self._last_send_t = -float("inf")
        self._last_rx_t = -float("inf")
        self._pending_rx = 0
        self._send_lock = threading.Lock()
        with world.lock:
            world.wire.add(self)
            world.host_buses.append(self)
            if world.mode == "realtime":
                world.inboxes.append(self)
        can.BusABC.__init__(self, channel=channel, **kwargs)

    # ------------------------------------------------------------------ sending
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._is_shutdown:
            raise can.CanOperationError("the simulated bus is shut down")
        world = self.world
        if world.mode == "realtime":
            self._arrive(msg)
            return
        with world.lock:
            t = world.now
            # an adapter is a FIFO: a frame never overtakes the one sent before it
            t_wire = max(t + world.timing.send_latency_s(), self._last_send_t)
            self._last_send_t = t_wire
            if t_wire > t:
                world.schedule(t_wire, lambda: self._enter_wire(msg), bus=True)
            else:
                self._enter_wire(msg)
        world.settle()

    def arrived_at(self, sent_wall_s: float = 0.0) -> float:
        """Realtime: when what the calling thread hands over (a frame, a periodic frame's
        request) reached this machine [s]: ``arrival``'s stamp, else now. A stamp that is only
        an upper bound (more bytes were waiting behind the frame: the kernel merges what arrived
        before the reader came into one segment, stamped with the last part's time) gives way
        to ``sent_wall_s``, when the sender handed the frame over [s, :func:`time.time`;
        python-can-remote carries ``Message.timestamp``], if it lies within the second before."""
        now = time.monotonic()
        got = self._arrival() if self._arrival is not None else None
        if got is None or not now - 1.0 < got[0] <= now:  # off by > 1 s: not one
            return now
        t, exact = got
        sent = sent_wall_s - (time.time() - now)
        return t if exact or not t - 1.0 < sent <= t else sent

    def _arrive(self, msg: can.Message) -> None:
        """Realtime: the frame reaches the adapter now and enters the wire after the send
        latency, through the inbox (:class:`Endpoint`), in FIFO order."""
        t = self.arrived_at(msg.timestamp)
        with self._send_lock:
            t_wire = t + self.world.timing.send_latency_s()
            self._last_send_t = t_wire = max(t_wire, self._last_send_t)
            self.inbox.append((t_wire, msg))
        self.world._kick()

    def _enter_wire(self, msg: can.Message) -> None:
        if not self._is_shutdown:
            self.tx.append(msg)
            self.world._kick()

    def _send_periodic_internal(
        self,
        msgs: Sequence[can.Message] | can.Message,
        period: float,
        duration: float | None = None,
        autostart: bool = True,
        modifier_callback: Callable[[can.Message], None] | None = None,
    ) -> CyclicSendTaskABC:
        if modifier_callback is not None or not autostart:
            raise can.CanOperationError(
                "the simulated bus' periodic tasks start at once and take no modifier"
            )
        with self.world.lock:
            return _WorldCyclicTask(self, msgs, period, duration)

    # ------------------------------------------------------------------ receiving
    def deliver(self, msg: can.Message) -> None:
        """A frame at the end of its wire time: stamped with that time (as an adapter with
        hardware timestamps does), handed to the host after the timing model's latency, in
        the order the frames were on the wire."""
        timing = self.world.timing
        if msg.is_rx and timing.drop_received():
            return
        latency = timing.receive_latency_s() if msg.is_rx else 0.0
        t = max(msg.timestamp + latency, self._last_rx_t)
        self._last_rx_t = t
        if t > msg.timestamp or self._pending_rx:
            # off the wire, in the adapter: the wire is quiet, a host send does not wait for it
            self._pending_rx += 1
            self.world.schedule(t, lambda: self._put_later(msg))
        else:
            self._put(msg)

    def _put_later(self, msg: can.Message) -> None:
        self._pending_rx -= 1
        self._put(msg)

    def _put(self, msg: can.Message) -> None:
        with self._cond:
            self._rx.append(msg)
            self._cond.notify_all()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        with self._cond:
            self._recv_used = True
            if not self._rx:
                self._recv_idle = True
                self._cond.notify_all()
                self._cond.wait_for(lambda: bool(self._rx) or self._is_shutdown, timeout)
            if self._rx:
                self._recv_idle = False
                msg = self._rx.popleft()
                if self.wall_timestamps:  # the world's time is time.monotonic()
                    msg.timestamp += wall_minus_monotonic()
                return msg, False
            return None, False

    def wait_drained(self, timeout_s: float = 2.0) -> bool:
        """Wait (really) until the thread reading this bus has taken every delivered frame and
        come back for more (so its callbacks have run). False on timeout; True at once if
        nobody reads the bus."""
        with self._cond:
            if not self._recv_used:
                return True
            return self._cond.wait_for(
                lambda: (not self._rx and self._recv_idle) or self._is_shutdown, timeout_s
            )

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        with self.world.lock:
            self.world.wire.remove(self)
            if self in self.world.host_buses:
                self.world.host_buses.remove(self)
            if self in self.world.inboxes:
                self.world.inboxes.remove(self)
        with self._cond:
            self._cond.notify_all()


class Gateway(Endpoint):
    """Bridge between the simulated wire and a real python-can bus (realtime worlds): frames
    from the real bus enter the wire when they arrive, frames on the wire go to the real bus at
    the end of their wire time."""

    name = "gateway"

    def __init__(self, world: World, bus: can.BusABC) -> None:
        super().__init__()
        self.world, self.bus = world, bus
        self._out: queue.SimpleQueue[can.Message | None] = queue.SimpleQueue()
        self._stop = threading.Event()
        with world.lock:
            world.wire.add(self)
            world.inboxes.append(self)
        self._rx = threading.Thread(target=self._receive, name="sim-gateway-rx", daemon=True)
        self._tx = threading.Thread(target=self._transmit, name="sim-gateway-tx", daemon=True)
        self._rx.start()
        self._tx.start()

    def deliver(self, msg: can.Message) -> None:
        self._out.put(msg)

    def _receive(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(0.05)
            except (can.CanError, OSError, ValueError):
                if self._stop.is_set():
                    return
                time.sleep(0.01)
                continue
            if msg is None or msg.is_error_frame:
                continue
            # stamped now, without waiting for the world (Endpoint.inbox)
            self.inbox.append((time.monotonic(), msg))
            self.world._kick()

    def _transmit(self) -> None:
        while True:
            msg = self._out.get()
            if msg is None:
                return
            try:
                self.bus.send(
                    can.Message(
                        arbitration_id=msg.arbitration_id,
                        is_extended_id=msg.is_extended_id,
                        is_remote_frame=msg.is_remote_frame,
                        dlc=msg.dlc,
                        data=bytes(msg.data),
                    )
                )
            except (can.CanError, OSError, ValueError):
                pass  # the real bus is gone: the serving side reports it

    def close(self) -> None:
        self._stop.set()
        self._out.put(None)
        with self.world.lock:
            self.world.wire.remove(self)
            if self in self.world.inboxes:
                self.world.inboxes.remove(self)
        for t in (self._rx, self._tx):
            if t is not threading.current_thread():
                t.join()
