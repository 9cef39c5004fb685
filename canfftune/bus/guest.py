"""The tool's network on somebody else's bus: it addresses only its drives, it logs every frame,
it knows who else talks (:mod:`.watch`).

:class:`GuestNetwork` is a ``canopen.Network`` whose :meth:`~GuestNetwork.send_message` (every
frame the tool sends goes through it: SDO requests, canopen's NMT commands, PDOs, SYNC) refuses,
before anything reaches the bus, a frame addressed to a node that is not one of its drives:

- an NMT command (COB-ID 0x000) must name one of the drives in its second byte, never 0 (all
  nodes);
- an SDO request (0x600 + id) and a node-guarding request (remote frame on 0x700 + id) must go
  to a drive; an SDO answer (0x580 + id) or an EMCY (0x080 + id) is never sent;
- a heartbeat (0x700 + id, a data frame) only with the tool's own node id.

SYNC, TIME and PDO frames name no node and pass. It is a metered network
(:class:`~.meter.MeteredNetwork`: ``net.meter`` counts every frame sent and received, the one
count of the run's bus use); every frame sent is also written to the bus log (:mod:`.buslog`),
and every frame received goes to the log and the watch through the notifier. The tool's
heartbeat (:meth:`GuestNetwork.start_heartbeat`) is a cyclic task of the adapter
(``bus.send_periodic``: the kernel's on SocketCAN, the World's on the simulated bus), so it
goes on if the tool's process stalls and stops with it; where the adapter's task could outlive
the process (python-can-remote: the hub sends it) it is a thread of the tool instead.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import can
import canopen
from can.broadcastmanager import ThreadBasedCyclicSendTask
from canopen.network import MessageListener

from ..errors import BusError
from .buslog import BusLog
from .clock import MONOTONIC, Clock
from .echo import EchoMarker, echoes_unmarked
from .meter import MeteredNetwork
from .network import NOTIFIER_CYCLE_S, BusConfig, open_bus
from .watch import BusWatch

#: the NMT state byte of the tool's heartbeat: Operational (CiA 301)
TOOL_HEARTBEAT_STATE = 0x05
#: the interfaces (bus classes' modules) whose cyclic tasks end with the tool's process
_PROCESS_BOUND_CYCLIC = ("can.interfaces.socketcan", "can.interfaces.virtual", "canfftune_sim")


def refusal(
    can_id: int, data: bytes, remote: bool, drives: frozenset[int], tool_id: int
) -> str | None:
    """Why the frame may not be sent (module docstring), None if it may."""
    if can_id > 0x7FF:
        return None  # an extended frame is no CANopen service
    ids = ", ".join(str(n) for n in sorted(drives))
    if can_id == 0x000:
        target = data[1] if len(data) >= 2 else None
        if target in drives:
            return None
        who = "all nodes (broadcast)" if target == 0 else f"node {target}"
        cmd = f"0x{data[0]:02X}" if data else "(empty)"
        return f"NMT command {cmd} to {who}: the tool addresses node {ids} only"
    node, service = can_id & 0x7F, can_id & 0x780
    why = None
    if service == 0x600 or (service == 0x700 and remote):
        kind = "SDO request" if service == 0x600 else "node guarding"
        if node not in drives:
            why = f"{kind} to node {node} (0x{can_id:03X}): the tool addresses node {ids} only"
    elif service == 0x700 and node != tool_id:
        why = f"a heartbeat as node {node} (0x{can_id:03X})"
    elif service in (0x580, 0x080) and node:
        why = f"0x{can_id:03X} (an SDO answer or EMCY of node {node}): the tool is no server"
    return why


def cyclic_task_ends_with_process(bus: can.BusABC) -> bool:
    """Whether ``bus.send_periodic`` runs where it dies with this process: SocketCAN (the
    kernel's broadcast manager, bound to the process' socket), the simulated bus (the World,
    in this process), python-can's virtual bus (a thread here). Not python-can-remote: its
    cyclic task runs in the hub, which may go on sending after the tool was killed (seen with
    python-can-remote 0.3: a hub that fails to send to a dead client never stops its tasks),
    nor an adapter whose firmware sends."""
    module = type(bus).__module__
    return module.startswith(_PROCESS_BOUND_CYCLIC)


class GuestNetwork(MeteredNetwork):
    """A metered canopen network that addresses only ``drives`` (module docstring);
    ``tool_id`` is the tool's node id, ``log`` the bus log (None: none), ``watch`` who else
    talks, ``clock`` times the meter's periodic frames; ``echoes``: the bus hands the tool's
    frames back (``receive_own_messages``)."""

    def __init__(
        self,
        bus: can.BusABC,
        drives: Iterable[int],
        tool_id: int,
        watch: BusWatch,
        log: BusLog | None = None,
        clock: Clock = MONOTONIC,
        echoes: bool = False,
    ) -> None:
        super().__init__(bus, clock)
        self.drives = frozenset(drives)
        self.tool_id = tool_id
        self.watch = watch
        self.log = log
        self.heartbeat: Any = None
        #: set by the run's guest session after listening: the SYNC to pace on (``--sync
        #: external``), None: the tool produces SYNC itself
        self.external_sync: Any = None
        #: marks the echoes an interface leaves unmarked (:mod:`.echo`), None where it marks them
        self.echo = EchoMarker() if echoes and echoes_unmarked(bus) else None
        first: list[can.Listener] = [] if self.echo is None else [self.echo]
        listeners: list[can.Listener] = [*first, MessageListener(self), self.meter, watch]
        self.listeners = listeners + ([log] if log is not None else [])  # type: ignore[assignment]

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        """Send one frame (refused with a BusError if it addresses another node) and count it."""
        why = refusal(can_id, bytes(data), remote, self.drives, self.tool_id)
        if why is not None:
            raise BusError(f"refusing to send {why}")
        super().send_message(can_id, data, remote)

    def sending(self, msg: can.Message) -> None:
        """Log a frame before it leaves: the log keeps cause before effect."""
        if self.echo is not None:
            self.echo.sent(msg)
        if self.log is not None:
            self.log.sent(msg)

    def send_periodic(
        self, can_id: int, data: bytes, period: float, remote: bool = False
    ) -> canopen.network.PeriodicMessageTask:
        """A cyclic frame of the adapter (checked like :meth:`send_message`)."""
        why = refusal(can_id, bytes(data), remote, self.drives, self.tool_id)
        if why is not None:
            raise BusError(f"refusing to send {why}")
        if self.log is not None:
            self.log.echoed.add(can_id)  # logged by its echo, if the interface echoes
        if self.echo is not None:
            self.echo.cyclic.add(can_id)
        return super().send_periodic(can_id, data, period, remote)

    def start_heartbeat(self, period_s: float) -> None:
        """The tool's heartbeat: 0x700 + tool id, state Operational, every ``period_s`` [s]:
        the adapter's cyclic task where it ends with the tool's process (module docstring),
        else a thread of this process."""
        if self.heartbeat is not None:
            return
        if self.bus is None:
            raise BusError("the heartbeat needs a connected bus")
        cob = 0x700 + self.tool_id
        data = bytes([TOOL_HEARTBEAT_STATE])
        if cyclic_task_ends_with_process(self.bus):
            self.heartbeat = self.send_periodic(cob, data, period_s)
            return
        msg = can.Message(arbitration_id=cob, data=data, is_extended_id=False)
        if self.echo is not None:
            self.echo.cyclic.add(cob)
        self.heartbeat = ThreadBasedCyclicSendTask(self.bus, self.send_lock, msg, period_s)
        stop, stopped = self.heartbeat.stop, self.meter.periodic(msg, period_s)

        def stop_and_count() -> None:
            stop()
            stopped()

        self.heartbeat.stop = stop_and_count

    def stop_heartbeat(self) -> None:
        """Stop the tool's heartbeat (idempotent)."""
        task, self.heartbeat = self.heartbeat, None
        if task is not None:
            try:
                task.stop()
            except (can.CanError, OSError):
                pass  # the bus is gone: so is the task


@contextmanager
def guest_network(
    cfg: BusConfig,
    drives: Iterable[int],
    tool_id: int,
    log_path: Path | None = None,
    stamp: Callable[[], float] = time.time,
    sync_ids: Iterable[int] = (),
    clock: Clock = MONOTONIC,
) -> Iterator[GuestNetwork]:
    """A connected :class:`GuestNetwork` over a new python-can bus for ``drives``, logging to
    ``log_path`` (None: no log) with sent frames stamped by ``stamp``, its periodic frames
    counted on ``clock``; always disconnected (heartbeat stopped, log closed) on exit."""
    ids = frozenset(drives)
    if tool_id in ids:
        raise BusError(
            f"the tool's node id {tool_id} is the drive's; give the tool another "
            "([canopen] tool_node_id or --tool-node-id)"
        )
    bus = open_bus(cfg)
    try:
        log = BusLog(log_path, stamp) if log_path is not None else None
    except BaseException:
        bus.shutdown()
        raise
    watch = BusWatch(ids, tool_id, sync_ids)
    net = GuestNetwork(bus, ids, tool_id, watch, log, clock, cfg.receive_own_messages)
    net.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
    try:
        net.connect()
    except Exception as err:
        bus.shutdown()
        if log is not None:
            log.stop()
        raise BusError(f"cannot start the CANopen network on {cfg.describe()} ({err})") from err
    try:
        yield net
    finally:
        net.stop_heartbeat()
        net.disconnect()
        if log is not None:
            log.stop()
