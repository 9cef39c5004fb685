"""The CSP stream: SYNC on absolute deadlines, a setpoint right after each SYNC, and every
frame of the run with its time.

``pacing = "wall_clock"`` (every real drive): the SYNC comes from the bus' periodic sender
(python-can's ``send_periodic``: the kernel's broadcast manager on SocketCAN, exact on the
simulated bus), so the host's own hiccups never delay or bunch a SYNC; the tool sends setpoint
``j`` a little after SYNC ``j - 1`` (deadline ``t0 + (j - 1) * T + lead``), so it is latched at
SYNC ``j`` (CiA 301: synchronous RPDO data take effect at the next SYNC). If the host wakes late
past the next SYNC, the setpoints go on from where they were (the drive held the last target;
skipping setpoints would be a position step) and the late cycles show in the frames' times.
``pacing = "lockstep"`` (only a simulated test drive that declares itself one): setpoint, SYNC,
wait for the TPDOs, next.

:class:`Capture` collects, in the network's receive thread, the tool's own SYNC and setpoint
frames as they went on the wire (``receive_own_messages``; without them the host's send times
stand in) and each TPDO's frames, in order, with their timestamps; and runs the live checks of
:class:`Watch` on every TPDO frame.
"""

from __future__ import annotations

import math
import struct
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import canopen

from ...bus.clock import Clock
from ...config.csp import CspConfig
from ...errors import DriveError

#: how long after a SYNC deadline the setpoint for the next SYNC is sent [s] (at most a quarter
#: period): the SYNC is on the wire by then, the setpoint has the rest of the period to arrive
SETPOINT_LEAD_S = 0.2e-3
#: a setpoint sent closer than this to the next SYNC [s] (at most a quarter period) is taken to
#: arrive after it: the next setpoint then waits a period, so a late host makes the drive hold one
#: period, never skip a setpoint
ARRIVAL_GUARD_S = 0.3e-3
#: SYNCs streamed after the last setpoint was latched (it is reached one period later; the rest
#: covers the drive's own latency)
TAIL_SYNCS = 4

#: ``(value of the field) -> message or None``: a live check of one TPDO field
Check = Callable[[float], "str | None"]


@dataclass(frozen=True)
class FieldCheck:
    """A live check of one field of one TPDO: which TPDO, the byte offset, the struct format,
    and the check."""

    tpdo: int
    offset: int
    fmt: str
    check: Check


@dataclass
class Capture:
    """Frames of one run (module docstring): ``sync_t``/``rpdo_t`` the own frames' times,
    ``tpdo[i]`` TPDO ``i``'s (time, data) in order, ``failure`` the first live-check message."""

    n_tpdos: int
    checks: Sequence[FieldCheck] = ()
    sync_t: list[float] = field(default_factory=list)
    rpdo_t: list[float] = field(default_factory=list)
    tpdo: list[list[tuple[float, bytes]]] = field(default_factory=list)
    failure: str | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        self.tpdo = [[] for _ in range(self.n_tpdos)]

    def on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """An own SYNC came back from the wire."""
        with self.lock:
            self.sync_t.append(float(timestamp))

    def on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """An own setpoint came back from the wire."""
        with self.lock:
            self.rpdo_t.append(float(timestamp))

    def on_tpdo(self, i: int, data: bytes, timestamp: float) -> None:
        """A frame of TPDO ``i``: kept, and checked."""
        with self.lock:
            self.tpdo[i].append((float(timestamp), bytes(data)))
            if self.failure is not None:
                return
            for c in self.checks:
                if c.tpdo == i and len(data) >= c.offset + struct.calcsize(c.fmt):
                    msg = c.check(float(struct.unpack_from(c.fmt, data, c.offset)[0]))
                    if msg is not None:
                        self.failure = msg
                        return

    def count(self, i: int) -> int:
        """Frames of TPDO ``i`` so far."""
        with self.lock:
            return len(self.tpdo[i])

    def raise_failure(self) -> None:
        """Raise the first live check that failed (DriveError)."""
        if self.failure is not None:
            raise DriveError(self.failure)


@dataclass
class Subscription:
    """The capture's callbacks on a network, taken off again by :meth:`close`."""

    net: canopen.Network
    pairs: list[tuple[int, Callable[[int, bytearray, float], None]]] = field(default_factory=list)

    def add(self, cob: int, cb: Callable[[int, bytearray, float], None]) -> None:
        """Subscribe ``cb`` to ``cob``."""
        self.net.subscribe(cob, cb)
        self.pairs.append((cob, cb))

    def close(self) -> None:
        """Unsubscribe everything."""
        for cob, cb in self.pairs:
            try:
                self.net.unsubscribe(cob, cb)
            except (KeyError, ValueError):
                pass
        self.pairs.clear()


@dataclass
class StreamLog:
    """What the stream did: the host's clock time of SYNC 0 and of each setpoint [s], the SYNC
    period [s], how many SYNCs belong to the move, whether it was paced lockstep, and the
    periodic SYNC (still running when the stream returns: the drive is disabled first, then
    :meth:`stop_sync`, so that a SYNC-monitoring drive never misses one while it follows)."""

    period_s: float
    t0: float = math.nan
    setpoint_t: list[float] = field(default_factory=list)
    syncs: int = 0
    lockstep: bool = False
    sync_task: Any = None

    def stop_sync(self) -> None:
        """Stop the periodic SYNC (idempotent)."""
        if self.sync_task is not None:
            self.sync_task.stop()
            self.sync_task = None


def _send(net: canopen.Network, payloads: Sequence[tuple[int, bytes, int]], j: int) -> None:
    for cob, buf, size in payloads:
        net.send_message(cob, buf[j * size : (j + 1) * size])


def stream_wall_clock(
    net: canopen.Network,
    cfg: CspConfig,
    payloads: Sequence[tuple[int, bytes, int]],
    n: int,
    capture: Capture,
    clock: Clock,
    progress: Callable[[float, float], None],
) -> StreamLog:
    """Stream ``n`` setpoints (``payloads``: per RPDO its COB-ID, all cycles' data, the frame
    size) against the periodic SYNC (module docstring)."""
    period = 1.0 / cfg.cycle_hz
    lead = min(SETPOINT_LEAD_S, period / 4)
    guard = min(ARRIVAL_GUARD_S, period / 4)
    log = StreamLog(period)
    _send(net, payloads, 0)  # latched by SYNC 0
    log.setpoint_t.append(clock.now())
    log.sync_task = net.send_periodic(cfg.sync_cob_id, b"", period)
    log.t0 = clock.now()
    slot = 0  # the SYNC after which the next setpoint goes out
    try:
        for j in range(1, n):
            clock.sleep_until(log.t0 + slot * period + lead)
            now = clock.now()
            # the SYNC that will have passed when this setpoint arrives (missed ones: go on)
            slot = max(slot, math.floor((now + guard - log.t0) / period))
            _send(net, payloads, j)
            log.setpoint_t.append(now)
            capture.raise_failure()
            slot += 1
            if j % 500 == 0:
                progress(j, n)
        log.syncs = slot + TAIL_SYNCS
        clock.sleep_until(log.t0 + (log.syncs - 1) * period + lead)
        capture.raise_failure()
    except BaseException:
        log.stop_sync()
        raise
    progress(n, n)
    return log


def stream_lockstep(
    net: canopen.Network,
    cfg: CspConfig,
    payloads: Sequence[tuple[int, bytes, int]],
    n: int,
    capture: Capture,
    clock: Clock,
    progress: Callable[[float, float], None],
) -> StreamLog:
    """Setpoint ``j``, SYNC ``j``, wait for SYNC ``j``'s TPDOs (a lockstep test drive only)."""
    log = StreamLog(1.0 / cfg.cycle_hz, lockstep=True)
    log.t0 = clock.now()
    for j in range(n + TAIL_SYNCS):
        _send(net, payloads, min(j, n - 1))
        log.setpoint_t.append(clock.now())
        net.send_message(cfg.sync_cob_id, b"")
        log.syncs += 1
        deadline = clock.now() + cfg.tpdo_timeout_s
        while min(capture.count(i) for i in range(capture.n_tpdos)) < log.syncs:
            if clock.now() > deadline:
                raise DriveError(
                    f"the lockstep test drive did not answer SYNC {j} within "
                    f"{cfg.tpdo_timeout_s:g} s"
                )
            clock.sleep_until(clock.now() + 1e-4)
        capture.raise_failure()
        if j % 500 == 0:
            progress(j, n)
    progress(n, n)
    return log


def wait_for_tpdos(capture: Capture, syncs: int, clock: Clock, timeout_s: float) -> None:
    """Wait up to ``timeout_s`` [s] until every TPDO answered ``syncs`` SYNCs (the last frames
    may still be on their way)."""
    deadline = clock.now() + timeout_s
    while clock.now() < deadline:
        if all(capture.count(i) >= syncs for i in range(capture.n_tpdos)):
            return
        clock.sleep_until(min(deadline, clock.now() + 1e-3))
