"""Simulated time: one event loop for the CAN wire, the drives on it and the host's timing.

Everything that happens in the simulation is an event at a time [s]: a frame's transmission
starting or ending on the wire (:mod:`canfftune_sim.canbus`), a node's own action (a drive's
control-loop tick, a TPDO it sends after a SYNC, its heartbeat), or a scheduled callback (a
host frame leaving the adapter after its latency, a periodic frame of
:meth:`~canfftune_sim.canbus.HostBus.send_periodic`). :class:`World` runs them in time order; at
equal times wire events first, then scheduled callbacks, then node wake-ups.

Two modes:

- ``"virtual"`` (in process, faster than real time, deterministic for a seed): time advances
  only when the host asks for it. :meth:`World.run_until` (what the host clock's
  ``sleep_until`` calls) runs every event up to a time; a frame the host sends runs the world
  until the wire is quiet again (:meth:`World.settle`: the frame and what is queued because of it,
  e.g. an SDO answer the drive's server sent at once, have left the wire; a receive latency of
  the host's adapter is not waited for: a host that waits for an answer waits on the clock).
  Between host calls no simulated time passes: the host's own computation is free.
- ``"realtime"``: a world thread runs each event when :func:`time.monotonic` reaches it, and
  ``World.now`` is in the :func:`time.monotonic` time base. Frames from other threads (the host's
  bus, a gateway to a real bus) enter the wire when they arrive: they are stamped with their
  arrival and enter in time order with the world's own events, also when the world thread runs
  late (a consumer's timeout never overtakes a frame that arrived before it). For
  serving the simulated drive to another process and for ``--realtime`` runs.

Nodes implement :class:`Node` and never block, sleep or read a wall clock: ``World.now`` is their
only clock, and every timed action is a :meth:`Node.next_wakeup` time. All callbacks run with
:attr:`World.lock` held.
"""

from __future__ import annotations

import heapq
import itertools
import math
import threading
import time
import uuid
import weakref
from collections.abc import Callable
from typing import TYPE_CHECKING, Literal, Protocol, cast

if TYPE_CHECKING:
    import can

    from .canbus import Endpoint, HostBus, NodePort, Wire
    from .hosttiming import HostTiming

Mode = Literal["virtual", "realtime"]

#: a node asking to be woken again at the same instant this often is a bug (an endless loop)
_MAX_SAME_INSTANT = 10_000
#: :meth:`World.settle` gives up after this much simulated time [s] (a wire that never gets
#: quiet, e.g. loaded beyond 100 %)
SETTLE_LIMIT_S = 1.0

_WORLDS: weakref.WeakValueDictionary[str, World] = weakref.WeakValueDictionary()


class Node(Protocol):
    """A participant with its own timing (a simulated drive)."""

    def next_wakeup(self) -> float:
        """Absolute time [s] of the node's next own action; ``math.inf`` if none."""
        ...

    def wake(self) -> None:
        """Act: called with ``World.now`` equal to the last :meth:`next_wakeup`."""
        ...

    def on_frame(self, msg: can.Message) -> None:
        """A frame delivered to the node at ``World.now`` (``msg.timestamp`` is that time)."""
        ...


class _Scheduled:
    __slots__ = ("t", "seq", "fn", "bus", "cancelled")

    def __init__(self, t: float, seq: int, fn: Callable[[], None], bus: bool) -> None:
        self.t, self.seq, self.fn, self.bus, self.cancelled = t, seq, fn, bus, False

    def __lt__(self, other: _Scheduled) -> bool:
        return (self.t, self.seq) < (other.t, other.seq)

    def cancel(self) -> None:
        self.cancelled = True


class World:
    """The simulated bus and its nodes on one clock (module docstring).

    :param mode: ``"virtual"`` or ``"realtime"``.
    :param bitrate_bit_s: The wire's bit rate [bit/s].
    :param channel: Name under which :class:`~canfftune_sim.canbus.HostBus` finds this world
        (the python-can ``channel``); default a unique name.
    :param timing: How the host behaves (wake-up lateness, adapter latencies); default ideal.
    :param lag_s: Realtime: the world thread runs each event this long [s] after its
        :func:`time.monotonic` time. Frames from other threads that are stamped with when they
        reached the machine (a kernel receive timestamp) still enter the wire at that time if
        the thread that hands them over was held up for less than this; what the world sends
        leaves this much later (its timestamps stay the wire times).
    """

    def __init__(
        self,
        mode: Mode = "virtual",
        bitrate_bit_s: int = 1_000_000,
        channel: str | None = None,
        timing: HostTiming | None = None,
        lag_s: float = 0.0,
    ) -> None:
        from .canbus import Wire
        from .hosttiming import HostTiming

        if mode not in ("virtual", "realtime"):
            raise ValueError(f"mode (={mode!r}) must be 'virtual' or 'realtime'")
        self.mode: Mode = mode
        if not 0.0 <= lag_s <= 1.0 or (lag_s and mode != "realtime"):
            raise ValueError(f"lag_s (={lag_s!r}) must be 0..1 s, and only in realtime mode")
        self.lag_s = float(lag_s)
        self.lock = threading.RLock()
        self.timing = timing if timing is not None else HostTiming.ideal()
        self.channel = channel or f"canfftune-sim-{uuid.uuid4().hex[:12]}"
        if self.channel in _WORLDS:
            raise ValueError(f"a simulated bus named {self.channel!r} exists already")
        _WORLDS[self.channel] = self
        self._now = time.monotonic() - self.lag_s if mode == "realtime" else 0.0
        self._heap: list[_Scheduled] = []
        self._seq = itertools.count()
        self._nodes: dict[Node, NodePort] = {}
        self.host_buses: list[HostBus] = []
        self.wire: Wire = Wire(self, bitrate_bit_s)
        self.clock = HostClock(self)
        self._closed = False
        #: realtime: wakes the world thread; set without the lock (:meth:`_kick`)
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._closers: list[Callable[[], None]] = []
        #: endpoints whose frames from other threads wait, stamped with their arrival, to enter
        #: the wire in order (gateways; host buses of a realtime world)
        self.inboxes: list[Endpoint] = []
        self._guard_t, self._guard_node, self._guard_n = math.nan, cast("Node | None", None), 0
        if mode == "realtime":
            self._thread = threading.Thread(
                target=self._realtime_loop, name=f"sim-world-{self.channel}", daemon=True
            )
            self._thread.start()

    # ------------------------------------------------------------------ registry
    @staticmethod
    def lookup(channel: str) -> World:
        """The open world named ``channel`` (KeyError if none)."""
        world = _WORLDS.get(channel)
        if world is None or world._closed:
            raise KeyError(channel)
        return world

    # ------------------------------------------------------------------ time
    @property
    def now(self) -> float:
        """Simulated time [s] of the event being processed (or reached)."""
        return self._now

    # ------------------------------------------------------------------ participants
    def attach(self, node: Node, name: str = "node") -> NodePort:
        """Put ``node`` on the wire; returns the port it sends through."""
        from .canbus import NodePort

        with self.lock:
            port = NodePort(self, node, name)
            self._nodes[node] = port
            self.wire.add(port)
            self._kick()
            return port

    def detach(self, node: Node) -> None:
        """Take ``node`` off the wire (no-op if it is not on it)."""
        with self.lock:
            port = self._nodes.pop(node, None)
            if port is not None:
                self.wire.remove(port)

    def host_bus(self, **kwargs: object) -> HostBus:
        """A python-can bus for the host on this wire (:class:`~canfftune_sim.canbus.HostBus`)."""
        from .canbus import HostBus

        return HostBus(channel=self.channel, **kwargs)  # type: ignore[arg-type]

    def gateway(self, bus: can.BusABC) -> Callable[[], None]:
        """Bridge the wire to a real python-can ``bus`` (realtime only); returns its closer."""
        from .canbus import Gateway

        if self.mode != "realtime":
            raise ValueError("a gateway to a real bus needs mode='realtime'")
        gw = Gateway(self, bus)
        self._closers.append(gw.close)
        return gw.close

    # ------------------------------------------------------------------ scheduling
    def schedule(self, t: float, fn: Callable[[], None], *, bus: bool = False) -> _Scheduled:
        """Run ``fn`` at time ``t`` [s] (lock held). ``bus``: it puts a frame on the wire, so
        :meth:`settle` waits for it. Returns a handle with ``cancel()``."""
        with self.lock:
            item = _Scheduled(max(t, self._now), next(self._seq), fn, bus)
            heapq.heappush(self._heap, item)
            self._kick()
            return item

    def _kick(self) -> None:
        """Realtime: wake the world thread to look at its events again. Needs no lock, so a
        thread handing over a frame never waits for the world to finish what it is doing."""
        if self.mode == "realtime":
            self._wake.set()

    def _next_node(self) -> tuple[float, Node | None]:
        best_t, best = math.inf, None
        for node in self._nodes:
            t = node.next_wakeup()
            if t < best_t:
                best_t, best = t, node
        return best_t, best

    def _next_arrival(self) -> tuple[float, Endpoint | None]:
        best_t, best = math.inf, None
        for gw in self.inboxes:
            t = gw.next_arrival()
            if t < best_t:
                best_t, best = t, gw
        return best_t, best

    def _next_time(self) -> float:
        while self._heap and self._heap[0].cancelled:
            heapq.heappop(self._heap)
        t_heap = self._heap[0].t if self._heap else math.inf
        t_in = self._next_arrival()[0]
        return min(self.wire.next_event_time()[0], t_heap, self._next_node()[0], t_in)

    def _step(self, limit: float) -> bool:
        """Process the earliest event if it is due at or before ``limit``; False if none.
        At one instant: a frame's end (delivery), scheduled callbacks, a gateway frame's
        arrival, node wake-ups, and last the start of the next frame (so everything queued at
        that instant arbitrates)."""
        while self._heap and self._heap[0].cancelled:
            heapq.heappop(self._heap)
        t_wire, is_end = self.wire.next_event_time()
        t_heap = self._heap[0].t if self._heap else math.inf
        t_node, node = self._next_node()
        t_in, gw = self._next_arrival()
        t, rank = min((t_wire, 0 if is_end else 4), (t_heap, 1), (t_in, 2), (t_node, 3))
        if t > limit or t == math.inf:
            return False
        self._now = max(self._now, t)
        if rank in (0, 4):
            self.wire.step()
        elif rank == 1:
            heapq.heappop(self._heap).fn()
        elif rank == 2 and gw is not None:
            gw.admit()
        elif node is not None:
            self._same_instant_guard(node, t)
            node.wake()
        return True

    def _same_instant_guard(self, node: Node, t: float) -> None:
        if self._guard_t == t and self._guard_node is node:
            self._guard_n += 1
            if self._guard_n > _MAX_SAME_INSTANT:
                raise RuntimeError(f"{node!r} asks to be woken at t = {t!r} s again and again")
        else:
            self._guard_t, self._guard_node, self._guard_n = t, node, 0

    def _run_events(self, t: float) -> None:
        with self.lock:
            self._raise_error()
            while self._step(t):
                pass

    def run_until(self, t: float) -> None:
        """Run every event up to time ``t`` [s] and leave the clock at ``t`` (virtual mode).
        In realtime mode this waits (really) until the world thread has reached ``t``."""
        if self.mode == "realtime":
            delay = t + self.lag_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            self._run_events(t)
            return
        with self.lock:
            self._run_events(t)
            self._now = max(self._now, t)

    def settle(self) -> None:
        """Virtual mode: run events until nothing is on or queued for the wire (no frame in
        flight, in a transmit queue or on its way from the host's adapter), at most
        :data:`SETTLE_LIMIT_S` of simulated time. Realtime mode: nothing (the thread runs)."""
        if self.mode != "virtual":
            return
        with self.lock:
            self._raise_error()
            start = self._now
            while self.wire.busy() or any(not s.cancelled and s.bus for s in self._heap):
                if self._now - start > SETTLE_LIMIT_S or not self._step(math.inf):
                    break

    # ------------------------------------------------------------------ realtime thread
    def _realtime_loop(self) -> None:
        while True:
            with self.lock:
                if self._closed:
                    return
                self._wake.clear()  # a kick from now on ends the wait below
                try:
                    now = time.monotonic() - self.lag_s
                    while self._step(now):
                        pass
                    t_next = self._next_time()
                except BaseException as err:  # noqa: BLE001 - reported to the host's next call
                    self._error = err
                    return
            delay = min(t_next + self.lag_s - time.monotonic(), 0.05)
            if delay > 0:
                self._wake.wait(delay)

    def _raise_error(self) -> None:
        if self._error is not None:
            raise RuntimeError(f"the simulated world failed: {self._error!r}") from self._error

    # ------------------------------------------------------------------ shutdown
    def close(self) -> None:
        """Stop the world thread, the gateways and the host buses. Idempotent."""
        with self.lock:
            if self._closed:
                return
            self._closed = True
            self._kick()
            closers, self._closers = self._closers, []
            buses = list(self.host_buses)
            ports = list(self._nodes.values())
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()
        for close in closers:
            close()
        for bus in buses:
            bus.shutdown()
        for port in ports:
            port.shutdown()
        _WORLDS.pop(self.channel, None)

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class HostClock:
    """The host's clock on a :class:`World`: what the tool paces with.

    ``now()`` [s] is the world's time. ``sleep_until(t)``: virtual mode runs the world to ``t``
    plus the host timing model's wake-up lateness in steps of at most :attr:`STEP_S`, after
    each waiting until every host bus' receive thread has dispatched the frames delivered so
    far (another host thread that reads ``now()`` during a long sleep, e.g. one axis of a
    machine while another waits for its move, never sees the time more than a step ahead of
    the frames it was given: a drive's heartbeat does not look lost); realtime mode sleeps
    (busy-waiting the last :attr:`SPIN_S`).
    """

    #: realtime: the last part of a sleep is a busy-wait [s]
    SPIN_S = 0.001
    #: virtual: a sleep runs the world in steps of at most this much [s] (class docstring)
    STEP_S = 0.01

    def __init__(self, world: World) -> None:
        self.world = world

    @property
    def virtual(self) -> bool:
        """True if time passes only when the host waits on this clock (virtual mode): a wait
        for anything else (an SDO answer) must then go through :meth:`sleep_until` too."""
        return self.world.mode == "virtual"

    def drain(self) -> None:
        """Virtual mode: wait (really) until the host buses' receive threads have dispatched
        every frame delivered so far. Realtime: nothing."""
        if self.world.mode == "virtual":
            for bus in list(self.world.host_buses):
                bus.wait_drained()

    def stamp_offset(self) -> float:
        """This clock minus the frames' timestamps [s]: 0, both are the world's time."""
        return 0.0

    def now(self) -> float:
        """Simulated (virtual) or monotonic (realtime) time [s]."""
        if self.world.mode == "realtime":
            return time.monotonic()
        return self.world.now

    def sleep_until(self, t: float) -> None:
        """Return at time ``t`` [s] or later (see the class docstring)."""
        w = self.world
        if w.mode == "realtime":
            while True:
                left = t - time.monotonic()
                if left <= 0:
                    return
                time.sleep(left - self.SPIN_S if left > self.SPIN_S else 0)
        end = max(t, w.now) + w.timing.wake_lateness_s(w.now)
        while True:
            w.run_until(min(end, w.now + self.STEP_S))
            self.drain()
            if w.now >= end:
                return

    def sleep(self, dt_s: float) -> None:
        """``sleep_until(now() + dt_s)``."""
        self.sleep_until(self.now() + dt_s)
