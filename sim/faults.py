"""Fault injection for the simulated drive: what goes wrong on a real bus and in a real drive,
switchable and seeded, so the tests can show that canfftune ends every run in a safe state.

One :class:`FaultPlan` (frozen: what to inject) and one :class:`FaultState` (mutable: counters,
whether the node has gone silent) are shared by two layers:

- :class:`FaultyLink` sits between the simulated drive and its World port (the drive puts it
  there when the plan has frame faults). It loses, delays (in world time) or duplicates frames
  in both directions, corrupts the CRC of chosen SDO block transfers (the upload's end frame
  from the drive, the download's end frame from the tool), and drops every frame once the node
  is silent;
- :class:`~canfftune_sim.node.SimDrive` (``SimDrive(config, faults=plan)``) does what a drive
  does wrong: an SDO abort on a chosen object (read or write, from the n-th access, once or for
  good), a reset (boot-up message) or a fault (following error 0x8611 + EMCY) at a chosen moment,
  a refused CiA 402 transition, a recorder that never finishes, gains stored differently from
  what was written (clamped) or read back stale, a velocity actual that says the axis moves, an
  EMCY of any code and error register at a chosen moment (:class:`Emcy`: a warning, an error,
  or with a fault).

Whether a frame is lost (duplicated, delayed) is a hash of the plan's seed, the frame's bytes and
how often that same frame was seen before, not a draw from a shared random stream: a block
transfer loses the same frames whatever the polls between transfers.
"""

from __future__ import annotations

import hashlib
import threading
from collections import Counter, deque
from dataclasses import dataclass
from typing import Any

import can

from .timers import EPS_S

READ, WRITE, ANY = "read", "write", "any"

#: EMCY / 0x603F code of an injected following error (CiA 402)
FOLLOWING_ERROR = 0x8611
#: a real drive's answer to an access it cannot serve: "access failed due to a hardware error"
ABORT_HARDWARE = 0x06060000


@dataclass(frozen=True)
class At:
    """A moment in a run.

    ``index`` given: the ``nth`` (1-based) access to object ``index:subindex`` with ``op``
    ("read", "write" or "any"), counted by the drive at the request. ``program_cycle`` given: a
    program reaching that many cycles (checked after every loop cycle), or, in CSP, the drive's
    loop having followed targets for that many cycles (over the whole session). Neither: right
    away.
    """

    index: int | None = None
    subindex: int = 0
    op: str = ANY
    nth: int = 1
    program_cycle: int | None = None

    @property
    def immediate(self) -> bool:
        return self.index is None and self.program_cycle is None

    def describe(self) -> str:
        if self.index is not None:
            return f"{self.op} #{self.nth} of 0x{self.index:04X}:{self.subindex}"
        if self.program_cycle is not None:
            return f"program cycle {self.program_cycle}"
        return "start"


@dataclass(frozen=True)
class Abort:
    """Abort the SDO accesses ``op`` to ``index:subindex`` with ``code``: the ``nth`` one and,
    with ``times`` None, every one after it; else ``times`` of them."""

    index: int
    subindex: int
    op: str = ANY
    code: int = ABORT_HARDWARE
    nth: int = 1
    times: int | None = None


@dataclass(frozen=True)
class Emcy:
    """An EMCY the drive sends at ``at``: ``code`` (CiA 301 error code), ``register`` (0x1001
    error register in the frame) and, with ``fault``, the drive enters Fault with that code (no
    second EMCY)."""

    at: At
    code: int
    register: int
    fault: bool = False


@dataclass(frozen=True)
class FaultPlan:
    """What to inject. Probabilities are per frame and direction; the rest is described on the
    fields. The default plan injects nothing."""

    seed: int = 0
    #: probability that a frame is lost
    drop: float = 0.0
    #: probability that a frame arrives twice
    duplicate: float = 0.0
    #: probability that a frame is held back ``delay_s`` [s, world time] (and everything behind
    #: it in the same direction)
    delay: float = 0.0
    delay_s: float = 0.0
    #: ordinals (1-based) of the SDO block transfers whose CRC is corrupted
    corrupt_crc: tuple[int, ...] = ()
    aborts: tuple[Abort, ...] = ()
    #: from this moment the node neither sends nor receives a frame
    silent: At | None = None
    #: at this moment the node resets (power cycle, boot-up message)
    reset: At | None = None
    #: at this moment the node faults: following error 0x8611, EMCY, Fault
    fault: At | None = None
    #: CiA 402 transitions (from, to) by state name (``canfftune_sim.cia402.State``) the drive
    #: refuses: it answers the controlword write but stays where it is
    refuse: tuple[tuple[str, str], ...] = ()
    #: the recorder stops counting at this many samples and never reports "done"
    recorder_stall: int | None = None
    #: the drive stores at most this |value| for a feedforward gain (0x2001), whatever is written
    gain_clamp: float | None = None
    #: after a gain write, this many reads of that gain still return the value before the write
    stale_reads: int = 0
    #: velocity actual (0x606C) reads this [counts/s]: the axis seems to move
    velocity_counts_s: float | None = None
    #: EMCYs to send, each once at its moment (the moment's name is "emcy N", N its position)
    emcys: tuple[Emcy, ...] = ()
    #: at this moment a load torque of ``load_step_nm`` [N·m] starts acting on the axis and
    #: stays (a tool collision, a clamped slide): the moment is named "load step"
    load_step: At | None = None
    load_step_nm: float = 0.0

    @property
    def on_frames(self) -> bool:
        """True if the plan needs a :class:`FaultyLink` between the drive and its port."""
        return bool(
            self.drop or self.duplicate or self.delay or self.corrupt_crc or self.silent is not None
        )

    @property
    def program_moments(self) -> bool:
        """True if a moment is a program cycle (the drive then checks after every cycle)."""
        moments = (self.silent, self.reset, self.fault, self.load_step, *(e.at for e in self.emcys))
        return any(at is not None and at.program_cycle is not None for at in moments)


class FaultState:
    """The running side of a plan: what fired how often, whether the node is silent, the SDO
    block-transfer tracker. Shared by :class:`FaultyLink` and the SimDrive."""

    def __init__(self, plan: FaultPlan, node_id: int) -> None:
        self.plan = plan
        self.node_id = node_id
        self.silent = plan.silent is not None and plan.silent.immediate
        #: what was injected, how often: "drop", "duplicate", "delay", "crc", "abort",
        #: "silent", "reset", "fault", "load step", "refuse", "stall", "clamp", "stale",
        #: "velocity"
        self.injected: Counter[str] = Counter()
        if self.silent:
            self.injected["silent"] += 1
        self._seen: Counter[tuple[str, str, int, bytes]] = Counter()
        self._access: Counter[tuple[int, int, str]] = Counter()
        self._fired: set[str] = set()
        self._lock = threading.Lock()
        self._blocks = _BlockTracker(frozenset(plan.corrupt_crc), self.injected)

    # ---------------------------------------------------------------- moments
    def access(self, index: int, subindex: int, op: str) -> tuple[int | None, list[str]]:
        """The drive got a request ``op`` on ``index:subindex``: the abort code to answer with
        (or None) and the moments that fired ("silent", "reset", "fault")."""
        with self._lock:
            self._access[(index, subindex, op)] += 1
            n_op = self._access[(index, subindex, op)]
            n_any = sum(c for (i, s, _), c in self._access.items() if (i, s) == (index, subindex))
            code = None
            for rule in self.plan.aborts:
                if (rule.index, rule.subindex) != (index, subindex) or rule.op not in (op, ANY):
                    continue
                n = n_any if rule.op == ANY else n_op
                if n >= rule.nth and (rule.times is None or n < rule.nth + rule.times):
                    code = rule.code
                    self.injected["abort"] += 1
                    break
            fired = []
            for name, at in self._moments():
                if at is None or name in self._fired or at.index is None:
                    continue
                if (
                    (at.index, at.subindex) == (index, subindex)
                    and at.op in (op, ANY)
                    and (n_any if at.op == ANY else n_op) >= at.nth
                ):
                    fired.append(self._fire(name))
            return code, fired

    def cycle(self, program_cycles: int) -> list[str]:
        """A program has played ``program_cycles``: the moments that fired."""
        with self._lock:
            fired = []
            for name, at in self._moments():
                if at is None or name in self._fired or at.program_cycle is None:
                    continue
                if program_cycles >= at.program_cycle:
                    fired.append(self._fire(name))
            return fired

    def _moments(self) -> list[tuple[str, At | None]]:
        """Every moment of the plan with its name."""
        plan = self.plan
        out: list[tuple[str, At | None]] = [
            ("silent", plan.silent),
            ("reset", plan.reset),
            ("fault", plan.fault),
            ("load step", plan.load_step),
        ]
        return out + [(f"emcy {i}", e.at) for i, e in enumerate(plan.emcys)]

    def _fire(self, name: str) -> str:
        self._fired.add(name)
        self.injected["emcy" if name.startswith("emcy ") else name] += 1
        if name == "silent":
            self.silent = True
        return name

    def count(self, name: str) -> None:
        with self._lock:
            self.injected[name] += 1

    def speak_again(self) -> None:
        """End a silence (the cable is back): frames pass again."""
        with self._lock:
            self.silent = False

    # ---------------------------------------------------------------- frames
    def _roll(self, kind: str, direction: str, msg: can.Message) -> float:
        """A number in [0, 1) fixed by the seed, the frame and how often it was seen."""
        key = (kind, direction, msg.arbitration_id, bytes(msg.data))
        self._seen[key] += 1
        h = hashlib.blake2b(
            f"{self.plan.seed}|{kind}|{direction}|{msg.arbitration_id}|"
            f"{bytes(msg.data).hex()}|{self._seen[key]}".encode(),
            digest_size=8,
        ).digest()
        return int.from_bytes(h, "little") / 2.0**64

    def frames(self, msg: can.Message, direction: str) -> tuple[list[can.Message], float]:
        """What becomes of one frame (``direction`` "rx": to the drive, "tx": from it): the
        frames to pass on (none, one or two) and how long to hold them back [s]."""
        plan = self.plan
        with self._lock:
            if self.silent:
                self.injected["silent frames"] += 1
                return [], 0.0
            if plan.corrupt_crc:
                msg = self._blocks.see(msg, direction, self.node_id)
            if plan.drop and self._roll("drop", direction, msg) < plan.drop:
                self.injected["drop"] += 1
                return [], 0.0
            delay = 0.0
            if plan.delay and self._roll("delay", direction, msg) < plan.delay:
                self.injected["delay"] += 1
                delay = plan.delay_s
            if plan.duplicate and self._roll("duplicate", direction, msg) < plan.duplicate:
                self.injected["duplicate"] += 1
                return [msg, _copy(msg)], delay
            return [msg], delay


def _copy(msg: can.Message, data: bytes | None = None) -> can.Message:
    return can.Message(
        arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id,
        data=bytes(msg.data) if data is None else data,
        timestamp=msg.timestamp,
        channel=msg.channel,
    )


class _BlockTracker:
    """Follows SDO block transfers (CiA 301 §7.2.4.3) frame by frame, to find their end frames
    and corrupt the CRC of the chosen ones. Byte 0 alone cannot tell an end frame from a data
    segment (segments use every value of byte 0), so it keeps the transfer's phase."""

    def __init__(self, corrupt: frozenset[int], injected: Counter[str]) -> None:
        self.corrupt = corrupt
        self.injected = injected
        self.ordinal = 0
        self.this_one = False
        self.up = self.down = "idle"
        self.last_seq: int | None = None

    def see(self, msg: can.Message, direction: str, node_id: int) -> can.Message:
        if len(msg.data) < 8:
            return msg
        if direction == "rx" and msg.arbitration_id == 0x600 + node_id:
            return self._client(msg)
        if direction == "tx" and msg.arbitration_id == 0x580 + node_id:
            return self._server(msg)
        return msg

    def _corrupted(self, msg: can.Message) -> can.Message:
        if not self.this_one:
            return msg
        self.injected["crc"] += 1
        data = bytearray(msg.data)
        data[1] ^= 0xFF
        data[2] ^= 0x5A
        return _copy(msg, bytes(data))

    def _client(self, msg: can.Message) -> can.Message:
        b0 = msg.data[0]
        if self.down == "segments":
            if b0 == 0x80:  # abort
                self.down = "idle"
            elif b0 & 0x80:
                self.last_seq = b0 & 0x7F
            return msg
        if self.down == "end":
            self.down = "idle"
            if b0 & 0xE3 == 0xC1:  # end block download, with the tool's CRC
                return self._corrupted(msg)
            return msg
        if b0 == 0x80:
            self.up = self.down = "idle"
        elif b0 & 0xE1 == 0xC0:  # initiate block download
            self._start()
            self.down = "init"
        elif b0 & 0xE3 == 0xA0:  # initiate block upload
            self._start()
            self.up = "init"
        elif b0 == 0xA3 and self.up == "init":  # start upload
            self.up, self.last_seq = "segments", None
        elif b0 == 0xA2 and self.up == "segments":  # the tool acknowledges a sub-block
            if self.last_seq is not None and msg.data[1] == self.last_seq:
                self.up = "end"
            self.last_seq = None
        elif b0 == 0xA1:  # end of an upload
            self.up = "idle"
        return msg

    def _server(self, msg: can.Message) -> can.Message:
        b0 = msg.data[0]
        if b0 == 0x80:
            self.up = self.down = "idle"
            return msg
        if self.down == "init" and b0 & 0xE3 == 0xA0:  # initiate download response
            self.down, self.last_seq = "segments", None
        elif self.down == "segments" and b0 == 0xA2:  # the drive acknowledges a sub-block
            if self.last_seq is not None and msg.data[1] == self.last_seq:
                self.down = "end"
            self.last_seq = None
        elif self.up == "segments":
            if b0 & 0x80:
                self.last_seq = b0 & 0x7F
        elif self.up == "end":
            self.up = "idle"
            if b0 & 0xE3 == 0xC1:  # end block upload, with the drive's CRC
                return self._corrupted(msg)
        return msg

    def _start(self) -> None:
        self.ordinal += 1
        self.this_one = self.ordinal in self.corrupt
        self.last_seq = None


class FaultyLink:
    """Frame faults between a node and its World port (:meth:`FaultState.frames` decides).

    The World sees this object as the node (``world.attach(link)``); frames delivered to it go
    to ``inner.on_frame`` as the plan decides, and the node sends through :meth:`port`, a bus
    whose ``send`` applies the plan to the drive's frames. A frame held back ``delay_s`` holds
    back every frame behind it in the same direction (FIFO), released by a world-time
    wake-up: nothing sleeps.
    """

    def __init__(self, inner: Any, state: FaultState) -> None:
        self.inner = inner
        self.state = state
        self._port: can.BusABC | None = None
        #: held-back frames per direction: (release time [s], frame)
        self._held: dict[str, deque[tuple[float, can.Message]]] = {"rx": deque(), "tx": deque()}

    def port(self, port: can.BusABC) -> can.BusABC:
        """The bus the node sends through: ``port`` behind the plan's transmit faults."""
        self._port = port
        return _LinkPort(self)

    def _now(self) -> float:
        return float(self.inner.now())

    # ---------------------------------------------------------------- the World's node API
    def next_wakeup(self) -> float:
        held = [q[0][0] for q in self._held.values() if q]
        return min([self.inner.next_wakeup(), *held])

    def wake(self) -> None:
        now = self._now()
        self._release(now)
        if self.inner.next_wakeup() <= now + EPS_S:
            self.inner.wake()

    def on_frame(self, msg: can.Message) -> None:
        self._pass("rx", msg)

    # ---------------------------------------------------------------- frames
    def send(self, msg: can.Message) -> None:
        self._pass("tx", msg)

    def _pass(self, direction: str, msg: can.Message) -> None:
        frames, delay = self.state.frames(msg, direction)
        queue = self._held[direction]
        now = self._now()
        if not delay and not queue:
            for m in frames:
                self._deliver(direction, m)
            return
        release = max(now + delay, queue[-1][0] if queue else now)
        queue.extend((release, m) for m in frames)

    def _release(self, now: float) -> None:
        for direction, queue in self._held.items():
            while queue and queue[0][0] <= now + EPS_S:
                self._deliver(direction, queue.popleft()[1])

    def _deliver(self, direction: str, msg: can.Message) -> None:
        if direction == "tx":
            assert self._port is not None
            self._port.send(msg)
        else:
            msg.timestamp = self._now()
            self.inner.on_frame(msg)


class _LinkPort(can.BusABC):
    """The node's side of a :class:`FaultyLink`: sends through the plan."""

    def __init__(self, link: FaultyLink) -> None:
        self._link = link
        super().__init__(channel="faulty-link")
        self.channel_info = "faults between the node and its World port"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._link.send(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False
