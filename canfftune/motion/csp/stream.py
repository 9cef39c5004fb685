"""The CSP stream: SYNC on absolute deadlines, a setpoint right after each SYNC, and every
frame of the run with its time.

``pacing = "wall_clock"`` (every real drive): the SYNC comes from the bus' periodic sender
(python-can's ``send_periodic`` where the bus times it: the kernel's broadcast manager on
SocketCAN, a remote hub's own, exact on the simulated bus; else :mod:`.deadline`, which skips a
deadline rather than send it late in a burst), so the host's own hiccups never bunch a SYNC;
the tool sends setpoint ``j`` a little after SYNC ``j - 1`` (deadline
``t0 + (j - 1) * T + lead``), so it is latched at SYNC ``j`` (CiA 301: synchronous RPDO data
take effect at the next SYNC). If the host wakes (or its send returns) so late that the
setpoint reaches the bus after the next SYNC, the setpoints go on from where they were: the
next one waits for the SYNC after (the drive held the last target; skipping a setpoint would be
a double step) and the late cycles show in the frames' times.
``pacing = "lockstep"`` (only a simulated test drive that declares itself one): setpoint, SYNC,
wait for the TPDOs, next. With ``--sync external`` (another node produces the SYNC) the tool
sends no SYNC: :func:`stream_external` paces the setpoints on the SYNC frames it receives, on
the same grid (SYNC ``j - 1`` seen, setpoint ``j`` out).

Every cycle the stream calls ``alarm()`` (the drive's alarms: heartbeat lost, an EMCY, another
master; no bus I/O) and the live checks; either ends the stream at once (the drive holds the last
target it latched) and the path disables the drive while the SYNC still flows.

:class:`Capture` collects, in the network's receive thread, the tool's own SYNC and setpoint
frames as they went on the wire (``receive_own_messages``; without them the host's send times
stand in) and each TPDO's frames, in order, with their timestamps; and runs the live checks of
:class:`Watch` on every TPDO frame.
"""

from __future__ import annotations

import contextlib
import gc
import math
import struct
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import canopen

from ...bus.clock import Clock, is_virtual, tight_sleeps
from ...bus.meter import MeteredNetwork
from ...config.csp import CspConfig
from ...errors import CanfftuneError, DriveError
from .deadline import periodic_sync

#: how long after a SYNC deadline the setpoint for the next SYNC is sent [s] (at most a quarter
#: period): the SYNC is on the wire by then, the setpoint has the rest of the period to arrive
SETPOINT_LEAD_S = 0.2e-3
#: a setpoint handed to the bus closer than this to the next SYNC [s] (at most a quarter period),
#: or whose send returned after it, is taken to arrive after it: the next setpoint then waits a
#: period, so a late host makes the drive hold one period, never skip a setpoint (two in one
#: period: a double step)
ARRIVAL_GUARD_S = 0.3e-3
#: a received frame's timestamp, moved to the host's clock, further than this from the host's
#: clock at its arrival [s]: the interface stamps frames on another time base than assumed
STAMP_SANITY_S = 0.5
#: SYNCs streamed after the last setpoint was latched (it is reached one period later; the rest
#: covers the drive's own latency)
TAIL_SYNCS = 4

#: ``(value of the field) -> message or None``: a live check of one TPDO field
Check = Callable[[float], "str | None"]


@dataclass(frozen=True)
class FieldCheck:
    """A live check of one field of one TPDO: which TPDO, the byte offset, the struct format,
    the check, and what its failure raises (SafetyLimitError: a limit of motion was crossed,
    the path quick-stops the axis)."""

    tpdo: int
    offset: int
    fmt: str
    check: Check
    error: type[CanfftuneError] = DriveError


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
    failure_error: type[CanfftuneError] = DriveError
    lock: threading.Lock = field(default_factory=threading.Lock)
    #: frame timestamps [s]: SYNCs after ``gate_s`` and setpoints after ``rpdo_gate_s`` are
    #: kept, TPDOs after the first SYNC kept (an external SYNC flows before the stream starts);
    #: None: all are kept, and ``closed`` drops every frame until :meth:`open_at` is called
    gate_s: float | None = None
    rpdo_gate_s: float | None = None
    closed: bool = False
    #: the move's SYNCs (:meth:`end_after`): later SYNCs, and TPDOs from the first of them on,
    #: are dropped (the SYNC flows on after the move)
    max_syncs: int | None = None
    end_s: float | None = None

    def __post_init__(self) -> None:
        self.tpdo = [[] for _ in range(self.n_tpdos)]

    def on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """A SYNC came back from the wire (the own one, or the external producer's)."""
        with self.lock:
            if self.closed or (self.gate_s is not None and timestamp <= self.gate_s):
                return
            if self.max_syncs is not None and len(self.sync_t) >= self.max_syncs:
                self.end_s = float(timestamp) if self.end_s is None else self.end_s
                return
            self.sync_t.append(float(timestamp))

    def on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """An own setpoint came back from the wire."""
        with self.lock:
            if self.closed or (self.rpdo_gate_s is not None and timestamp <= self.rpdo_gate_s):
                return
            self.rpdo_t.append(float(timestamp))

    def open_at(self, sync_gate_s: float, rpdo_gate_s: float) -> None:
        """Keep the frames from these timestamps on (module docstring of :class:`Capture`)."""
        with self.lock:
            self.gate_s, self.rpdo_gate_s, self.closed = sync_gate_s, rpdo_gate_s, False

    def on_tpdo(self, i: int, data: bytes, timestamp: float) -> None:
        """A frame of TPDO ``i``: kept, and checked."""
        with self.lock:
            if self.closed or (
                self.gate_s is not None and (not self.sync_t or timestamp <= self.sync_t[0])
            ):
                return
            if self.end_s is not None and timestamp >= self.end_s:
                return
            self.tpdo[i].append((float(timestamp), bytes(data)))
            if self.failure is not None:
                return
            for c in self.checks:
                if c.tpdo == i and len(data) >= c.offset + struct.calcsize(c.fmt):
                    msg = c.check(float(struct.unpack_from(c.fmt, data, c.offset)[0]))
                    if msg is not None:
                        self.failure, self.failure_error = msg, c.error
                        return

    def end_after(self, syncs: int) -> None:
        """Keep the first ``syncs`` SYNCs and the TPDOs before the next one (a SYNC that flows
        on after the move: its own, or another producer's)."""
        with self.lock:
            self.max_syncs = syncs
            if len(self.sync_t) > syncs:
                self.end_s = self.sync_t[syncs]
                del self.sync_t[syncs:]
                end = self.end_s
                self.tpdo = [[f for f in frames if f[0] < end] for frames in self.tpdo]

    def count(self, i: int) -> int:
        """Frames of TPDO ``i`` so far."""
        with self.lock:
            return len(self.tpdo[i])

    def raise_failure(self) -> None:
        """Raise the first live check that failed (its FieldCheck's error)."""
        if self.failure is not None:
            raise self.failure_error(self.failure)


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


def send_setpoint(net: canopen.Network, payloads: Sequence[tuple[int, bytes, int]], j: int) -> None:
    """Setpoint ``j`` of every RPDO (``payloads``: per RPDO its COB-ID, all data, frame size)."""
    for cob, buf, size in payloads:
        net.send_message(cob, buf[j * size : (j + 1) * size])


@dataclass(frozen=True)
class Pacing:
    """What every stream needs besides its frames: the clock, the progress callback
    ``(done, total)`` and the drive's alarms (``alarm()`` raises DriveError with the one line)."""

    clock: Clock
    progress: Callable[[float, float], None]
    alarm: Callable[[], None]


def _cycle_check(capture: Capture, pace: Pacing) -> None:
    capture.raise_failure()
    pace.alarm()


def measure_pending(net: canopen.Network) -> None:
    """Before a stream: the network's bus meter measures the frames it holds now, so that it
    does not while the stream runs (:data:`~canfftune.bus.meter.BATCH`)."""
    if isinstance(net, MeteredNetwork):
        net.meter.flush()


#: the interpreter's thread switch interval while streaming [s]
STREAM_SWITCH_INTERVAL_S = 2e-4


@contextlib.contextmanager
def stream_priority(clock: Clock) -> Iterator[None]:
    """While streaming on a real clock (a virtual one stands still while the tool computes:
    nothing), the pacing thread is not held up by the tool's own Python: the garbage
    collector leaves the objects that existed before alone (:func:`gc.freeze`; a full
    collection of them, the object dictionary, the profile, numpy, rich, held every thread for
    15-100 ms once or twice per test program on this machine: tens of setpoints late on any
    bus; the stream's own objects are still collected), and a thread that wakes (the pacing
    one after its sleep) gets the interpreter within :data:`STREAM_SWITCH_INTERVAL_S` instead
    of the default 5 ms while the receive thread handles frames; its sleeps end on time
    (:func:`~canfftune.bus.clock.tight_sleeps`)."""
    if is_virtual(clock):
        yield
        return
    interval = sys.getswitchinterval()
    sys.setswitchinterval(min(interval, STREAM_SWITCH_INTERVAL_S))
    gc.freeze()
    try:
        with tight_sleeps():
            yield
    finally:
        gc.unfreeze()
        sys.setswitchinterval(interval)


def _grid(
    net: canopen.Network,
    payloads: Sequence[tuple[int, bytes, int]],
    n: int,
    capture: Capture,
    pace: Pacing,
    log: StreamLog,
    anchor: Callable[[int], float],
) -> int:
    """Setpoints 1..n-1, setpoint ``j`` at ``anchor(slot) + lead`` (``anchor(k)``: the host time
    of SYNC ``k``, SYNC 0 latching setpoint 0); returns the slot after the last setpoint."""
    period = log.period_s
    lead = min(SETPOINT_LEAD_S, period / 4)
    guard = min(ARRIVAL_GUARD_S, period / 4)
    clock = pace.clock
    slot = 0  # the SYNC after which the next setpoint goes out
    for j in range(1, n):
        clock.sleep_until(anchor(slot) + lead)
        now = clock.now()
        send_setpoint(net, payloads, j)
        # the SYNC that will have passed when this setpoint arrives: the guard after it was
        # handed over, or when the send returned if that is later (held up): the next setpoint
        # waits for the SYNC after it, else it would overwrite this one before any SYNC took it
        arrival = max(now + guard, clock.now())
        slot = max(slot, slot + math.floor((arrival - anchor(slot)) / period))
        log.setpoint_t.append(now)
        _cycle_check(capture, pace)
        slot += 1
        if j % 500 == 0:
            pace.progress(j, n)
    return slot


def stream_wall_clock(
    net: canopen.Network,
    cfg: CspConfig,
    payloads: Sequence[tuple[int, bytes, int]],
    n: int,
    capture: Capture,
    pace: Pacing,
    log: StreamLog,
) -> None:
    """Stream ``n`` setpoints (``payloads``: per RPDO its COB-ID, all cycles' data, the frame
    size) against the periodic SYNC (module docstring), into ``log``; the SYNC is left running
    (``log.stop_sync()`` once the drive is disabled)."""
    period, clock = log.period_s, pace.clock
    send_setpoint(net, payloads, 0)  # latched by SYNC 0
    log.setpoint_t.append(clock.now())
    log.sync_task = periodic_sync(net, cfg.sync_cob_id, period, clock)
    log.t0 = clock.now()
    slot = _grid(net, payloads, n, capture, pace, log, lambda k: log.t0 + k * period)
    log.syncs = slot + TAIL_SYNCS
    clock.sleep_until(log.t0 + (log.syncs - 1) * period + min(SETPOINT_LEAD_S, period / 4))
    _cycle_check(capture, pace)
    pace.progress(n, n)


@dataclass
class SyncSeen:
    """The external SYNC frames as the host saw them (period ``period_s`` [s]): the latest
    frame's timestamp and index (a frame the host missed still counts: the index follows the
    timestamps), and the time bases' offset, so that a frame's wire time on the host's clock is
    ``timestamp + offset``: the clock's own (:func:`~canfftune.bus.clock.stamp_offset`), else
    the smallest host clock minus timestamp seen (which adds the least receive latency)."""

    clock: Clock
    period_s: float
    known_offset: float | None = None
    count: int = 0
    index: int = -1
    stamp: float = math.nan
    offset: float = math.inf
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """One SYNC frame (the network's receive thread)."""
        now, ts = self.clock.now(), float(timestamp)
        with self.lock:
            step = 1 if self.count == 0 else max(1, round((ts - self.stamp) / self.period_s))
            self.index += step
            self.count += 1
            self.stamp = ts
            known = self.known_offset
            if known is not None and abs(now - ts - known) > STAMP_SANITY_S:
                known = self.known_offset = None  # the interface stamps on another base
            self.offset = known if known is not None else min(self.offset, now - ts)

    def latest(self) -> tuple[int, float, float]:
        """(index of the last frame, its timestamp, offset); index -1: none yet."""
        with self.lock:
            return self.index, self.stamp, self.offset


def stream_external(
    net: canopen.Network,
    seen: SyncSeen,
    payloads: Sequence[tuple[int, bytes, int]],
    n: int,
    capture: Capture,
    pace: Pacing,
    log: StreamLog,
    first_sync_timeout_s: float,
) -> None:
    """Stream ``n`` setpoints paced on another producer's SYNC (``seen``, subscribed to its
    COB-ID; its period is ``log.period_s``): setpoint 0 after a SYNC, latched by the next one
    (SYNC 0, the first the capture keeps), then as :func:`stream_wall_clock`."""
    period, clock = log.period_s, pace.clock
    deadline = clock.now() + first_sync_timeout_s
    while seen.latest()[0] < 0:
        if clock.now() > deadline:
            raise DriveError(
                f"no SYNC from the external producer within {first_sync_timeout_s:g} s "
                "(--sync external): is the machine's SYNC producer running?"
            )
        clock.sleep_until(clock.now() + min(period / 4, 1e-3))
    first, stamp, offset = seen.latest()
    guard = min(ARRIVAL_GUARD_S, period / 4)
    now = clock.now()
    # the SYNCs past ``stamp`` by the time setpoint 0 arrives: SYNC 0 is the one after them
    passed = max(0, math.floor((now + guard - (stamp + offset)) / period))
    prev = stamp + passed * period  # SYNC -1 (frame time base)
    capture.open_at(prev + period / 2, prev)
    send_setpoint(net, payloads, 0)
    log.setpoint_t.append(now)
    log.t0 = prev + period + offset  # SYNC 0 on the host's clock

    def anchor(k: int) -> float:
        """SYNC ``k`` on the host's clock, from the latest SYNC seen (follows the producer's
        clock, never the host's)."""
        i, ts, off = seen.latest()
        k_latest = i - first - passed - 1  # the latest SYNC seen is SYNC k_latest
        return ts + off + (k - k_latest) * period

    slot = _grid(net, payloads, n, capture, pace, log, anchor)
    log.syncs = slot + TAIL_SYNCS
    clock.sleep_until(anchor(log.syncs - 1) + min(SETPOINT_LEAD_S, period / 4))
    _cycle_check(capture, pace)
    pace.progress(n, n)


def stream_lockstep(
    net: canopen.Network,
    cfg: CspConfig,
    payloads: Sequence[tuple[int, bytes, int]],
    n: int,
    capture: Capture,
    pace: Pacing,
    log: StreamLog,
) -> None:
    """Setpoint ``j``, SYNC ``j``, wait for SYNC ``j``'s TPDOs (a lockstep test drive only)."""
    clock = pace.clock
    log.lockstep = True
    log.t0 = clock.now()
    for j in range(n + TAIL_SYNCS):
        send_setpoint(net, payloads, min(j, n - 1))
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
        _cycle_check(capture, pace)
        if j % 500 == 0:
            pace.progress(j, n)
    pace.progress(n, n)


def wait_for_tpdos(capture: Capture, syncs: int, clock: Clock, timeout_s: float) -> None:
    """Wait up to ``timeout_s`` [s] until every TPDO answered ``syncs`` SYNCs (the last frames
    may still be on their way)."""
    deadline = clock.now() + timeout_s
    while clock.now() < deadline:
        if all(capture.count(i) >= syncs for i in range(capture.n_tpdos)):
            return
        clock.sleep_until(min(deadline, clock.now() + 1e-3))
