"""The CSP stream: per cycle the RPDO(s) and a SYNC, the TPDO frames collected by cycle.

TPDO frames are attributed to cycles by the SYNC they followed, or exactly by the SYNC counter
the drive echoes (``csp.sync_echo``). ``pacing = "lockstep"`` sends the next SYNC once the last
cycle's TPDOs are in; ``"wall_clock"`` sends one every period of the injectable
:class:`~canfftune.bus.clock.Clock`.
"""

from __future__ import annotations

import struct
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from canopen.pdo import PdoMap

from ...bus.clock import Clock
from ...config.csp import CspConfig


class Capture:
    """TPDO frames of one run by cycle; the notifier thread adds, the streaming thread waits."""

    def __init__(self, n_cycles: int, n_maps: int, echo: Mapping[int, int], overflow: int) -> None:
        self.cond = threading.Condition()
        self.cycle = -1
        self.frames: list[list[bytes | None]] = [[None] * n_cycles for _ in range(n_maps)]
        self.have = [0] * n_cycles
        self.n_maps = n_maps
        self.echo, self.overflow = echo, overflow
        self.late = 0

    def begin(self, k: int) -> None:
        """Cycle ``k`` starts: frames from now on answer its SYNC."""
        with self.cond:
            self.cycle = k

    def on_frame(self, i: int, data: bytes) -> None:
        """A frame of TPDO ``i`` arrived (notifier thread)."""
        with self.cond:
            now = self.cycle
            k = now
            off = self.echo.get(i)
            if off is not None and len(data) > off:  # exact: the SYNC counter it answers
                k = now - (now % self.overflow + 1 - data[off]) % self.overflow
            if k < 0:
                return  # before this run
            if k < now:
                self.late += 1
            slot = self.frames[i]
            if slot[k] is None:
                self.have[k] += 1
            elif k == now:
                self.late += 1  # a second frame in this window: the first was a late one
            slot[k] = bytes(data)
            if self.have[now] == self.n_maps:
                self.cond.notify_all()

    def wait(self, k: int, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` [s] for every TPDO of cycle ``k``."""
        with self.cond:
            return self.cond.wait_for(lambda: self.have[k] == self.n_maps, timeout_s)


@dataclass(frozen=True)
class Payload:
    """Every cycle's data of one RPDO: its map, one buffer, and the frame size [bytes]."""

    pdo: PdoMap
    data: bytes
    size: int


@dataclass(frozen=True)
class Watch:
    """Where the statusword comes in (TPDO index, byte offset) and what checks it."""

    tpdo: int
    offset: int
    check: Callable[[int], None]


def stream(
    cfg: CspConfig,
    net_send: Callable[[int, bytes], None],
    payloads: Sequence[Payload],
    capture: Capture,
    watch: Watch,
    clock: Clock,
    progress: Callable[[float, float], None],
) -> None:
    """Send ``capture``'s cycles: the RPDO payloads, then SYNC (with its counter if configured;
    sent by ``net_send(cob_id, data)``), then wait (lockstep: for the TPDOs; wall clock: for the
    next period). Each cycle's statusword goes to ``watch.check`` as soon as it is in."""
    n = len(capture.have)
    ov = cfg.sync_counter_overflow
    syncs = [bytes([c % ov + 1]) for c in range(ov)] if ov else [b""]
    lockstep = cfg.pacing == "lockstep"
    period_s, timeout_s = 1.0 / cfg.cycle_hz, cfg.tpdo_timeout_s
    t0 = clock.now()
    for k in range(n):
        for p in payloads:
            p.pdo.data = bytearray(p.data[k * p.size : (k + 1) * p.size])
            p.pdo.transmit()
        capture.begin(k)
        net_send(cfg.sync_cob_id, syncs[k % len(syncs)])
        if lockstep:
            capture.wait(k, timeout_s)
            last = k
        else:
            clock.sleep_until(t0 + (k + 1) * period_s)
            last = k - 1
        frame = capture.frames[watch.tpdo][last] if last >= 0 else None
        if frame is not None:
            watch.check(struct.unpack_from("<H", frame, watch.offset)[0])
        if k % 500 == 0:
            progress(k, n)
    if not lockstep:
        capture.wait(n - 1, timeout_s)
    progress(n, n)
