"""The tool's own count of its bus use: every frame its network sent and received, and the wire
time they take at the bus' bit rate (:mod:`.wire`), on any python-can bus.

:class:`MeteredNetwork` is the canopen network every command opens (:func:`.network.network`):
it counts each frame it sends (SDO requests, NMT, PDOs, SYNC) and each frame the bus delivers
to it (a python-can listener on its notifier, :class:`BusMeter`); a periodic frame the adapter
sends by itself (``send_periodic``) is counted once per period it ran. This is the one count of
the tool's frames: the guest network (:class:`~.guest.GuestNetwork`) is a metered network too,
and its bus log (:mod:`.buslog`) only writes the frames (through :meth:`MeteredNetwork.sending`
and its own listener), it does not count them. The frames are kept compactly and measured in
batches::

    with network(cfg) as net:
        ...
        use = net.meter.use(bitrate_bit_s=500_000)   # BusUse(frames, payload_bytes, ...)
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

import can
import canopen

from .clock import MONOTONIC, Clock
from .wire import Frame, frames_bits

#: frames kept before they are measured (bounds the memory of a long run, ~10 MB). A batch is
#: measured at once in the thread that counts its last frame, ~3.5 us a frame (a 4096-frame
#: batch took 14-25 ms on this machine, a dozen CSP setpoints late): time-critical code measures
#: what is pending before it starts (:meth:`BusMeter.flush`), so a stream of fewer frames
#: never waits for a batch
BATCH = 1 << 16


@dataclass(frozen=True)
class BusUse:
    """Frames sent and received, their data bytes, and their wire time [s] at ``bitrate_bit_s``
    [bit/s] (None, with the wire time, when the bit rate is not known)."""

    frames: int
    payload_bytes: int
    bits: int
    bitrate_bit_s: int | None

    @property
    def wire_time_s(self) -> float | None:
        """How long the frames occupy the wire [s] (None without a bit rate)."""
        return None if not self.bitrate_bit_s else self.bits / self.bitrate_bit_s

    def as_dict(self) -> dict[str, Any]:
        """The ``bus`` object of ``tune --json``."""
        return {
            "frames": self.frames,
            "payload_bytes": self.payload_bytes,
            "wire_time_s": self.wire_time_s,
            "bitrate_bit_s": self.bitrate_bit_s,
        }


@dataclass
class _Periodic:
    frame: Frame
    period_s: float
    start_s: float
    stop_s: float | None = None


class BusMeter(can.Listener):
    """Counts frames (module docstring); thread-safe (the notifier thread receives, any thread
    sends). ``clock`` times the periodic frames."""

    def __init__(self, clock: Clock = MONOTONIC) -> None:
        self.clock = clock
        self._lock = threading.Lock()
        self._pending: list[Frame] = []
        self._frames = 0
        self._payload = 0
        self._bits = 0
        self._periodic: list[_Periodic] = []

    def on_message_received(self, msg: can.Message) -> None:
        """A frame the bus delivered; not the echo of the tool's own frame (``is_rx`` False,
        with ``receive_own_messages``): that was counted when it was sent."""
        if msg.is_rx and not msg.is_error_frame:
            self.count(msg)

    def count(self, msg: can.Message) -> None:
        """One frame on the wire (sent or received)."""
        frame = _frame(msg)
        with self._lock:
            self._pending.append(frame)
            if len(self._pending) >= BATCH:
                self._flush()

    def periodic(self, msg: can.Message, period_s: float) -> Callable[[], None]:
        """A frame the adapter sends every ``period_s`` [s] from now; returns what to call when
        it stops."""
        entry = _Periodic(_frame(msg), period_s, self.clock.now())
        with self._lock:
            self._periodic.append(entry)

        def stopped() -> None:
            if entry.stop_s is None:
                entry.stop_s = self.clock.now()

        return stopped

    def flush(self) -> None:
        """Measure the frames counted so far now (see :data:`BATCH`)."""
        with self._lock:
            self._flush()

    def _flush(self) -> None:
        if self._pending:
            self._bits += int(frames_bits(self._pending).sum())
            self._frames += len(self._pending)
            self._payload += sum(len(f.data) for f in self._pending)
            self._pending = []

    def use(self, bitrate_bit_s: int | None) -> BusUse:
        """What was counted so far, at ``bitrate_bit_s`` [bit/s] (None: unknown)."""
        now = self.clock.now()
        with self._lock:
            self._flush()
            frames, payload, bits = self._frames, self._payload, self._bits
            for p in self._periodic:
                end = now if p.stop_s is None else p.stop_s
                n = math.floor(max(end - p.start_s, 0.0) / p.period_s) + 1
                one = int(frames_bits([p.frame])[0])
                frames, payload, bits = frames + n, payload + n * len(p.frame.data), bits + n * one
        return BusUse(frames, payload, bits, bitrate_bit_s)


def _frame(msg: can.Message) -> Frame:
    data = b"" if msg.is_remote_frame else bytes(msg.data[: msg.dlc])
    return Frame(
        msg.arbitration_id, bool(msg.is_extended_id), bool(msg.is_remote_frame), msg.dlc, data
    )


class MeteredNetwork(canopen.Network):
    """A canopen network that counts its frames in :attr:`meter` (module docstring)."""

    def __init__(self, bus: can.BusABC | None = None, clock: Clock = MONOTONIC) -> None:
        super().__init__(bus)
        self.meter = BusMeter(clock)
        cast(list[can.Listener], self.listeners).append(self.meter)  # the notifier's

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        """Send one frame (as canopen's network does) and count it."""
        if not self.bus:
            raise RuntimeError("Not connected to CAN bus")
        msg = can.Message(
            # when it was handed over (python-can's time base): an interface over TCP
            # (python-can-remote) carries it to the other end, which may read it late
            timestamp=time.time(),
            is_extended_id=can_id > 0x7FF,
            arbitration_id=can_id,
            data=bytes(data),
            is_remote_frame=remote,
        )
        with self.send_lock:
            self.sending(msg)
            self.bus.send(msg)
        self.meter.count(msg)
        self.check()

    def sending(self, msg: can.Message) -> None:
        """Called with every frame just before it goes to the adapter (under the send lock):
        a subclass' bus log writes it here."""

    def send_periodic(
        self, can_id: int, data: bytes, period: float, remote: bool = False
    ) -> canopen.network.PeriodicMessageTask:
        """Start a periodic frame (canopen's) and count it per period until it stops."""
        task = super().send_periodic(can_id, data, period, remote)
        stopped = self.meter.periodic(
            can.Message(
                arbitration_id=can_id,
                is_extended_id=can_id > 0x7FF,
                data=data,
                is_remote_frame=remote,
            ),
            period,
        )
        stop = task.stop

        def stop_and_count() -> None:
            stop()
            stopped()

        task.stop = stop_and_count  # type: ignore[method-assign]
        return task
