"""How the simulated drive watches its master and tells it that it lives, in world time.

- heartbeat producer (0x1017, ms): the NMT state byte on 0x700 + node id every period, from the
  transition to Pre-Operational on (canopen's NMT slave, with its periodic-send thread replaced
  by a world timer);
- heartbeat consumer (0x1016:1 = node id << 16 | ms): once a heartbeat of that node has arrived,
  none for the time is a loss: EMCY 0x8130 (error register 0x11), then the CiA 402 abort
  connection option 0x6007: 1 fault 0x8130, 2 disable voltage, 3 quick stop, 0 nothing; the
  next heartbeat arms it again; 0x2FF1 (a simulator extra) reads the world times of the last
  heartbeat received and of the last loss reaction [s], and the world time now;
- communication watchdog (``watchdog_s``, a simulator option, not a CiA object): no SDO request
  (SYNC, RPDO) for that long while the power stage is on: fault 0x8130.
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING

import canopen

from .cia402 import State

if TYPE_CHECKING:
    from .node import SimDrive

logger = logging.getLogger(__name__)

#: 0x603F / EMCY code of a lost master: watchdog or heartbeat consumer (CiA 301)
COMMUNICATION_ERROR_CODE = 0x8130


class NmtSlave(canopen.nmt.NmtSlave):
    """canopen's NMT slave with the heartbeat producer on the drive's world timers instead of
    python-can's periodic-send thread."""

    def __init__(self, node_id: int, supervision: Supervision) -> None:
        super().__init__(node_id, supervision.drive.node)
        self._supervision = supervision

    def start_heartbeat(self, heartbeat_time_ms: int) -> None:
        self._heartbeat_time_ms = heartbeat_time_ms
        self._supervision.start_heartbeat(heartbeat_time_ms)

    def stop_heartbeat(self) -> None:
        self._supervision.start_heartbeat(0)

    def update_heartbeat(self) -> None:
        pass  # the producer reads the state when it sends


class Supervision:
    """Heartbeat producer and consumer, watchdog of one drive (module docstring)."""

    def __init__(self, drive: SimDrive) -> None:
        self.drive = drive
        self._watched: int | None = None
        self._period_s = 0.0
        #: world times [s] of the last heartbeat of the watched node and of the last loss
        #: reaction (0.0: none yet); 0x2FF1:1 and :2
        self.last_heartbeat_s = 0.0
        self.loss_s = 0.0
        node = drive.node
        nmt = NmtSlave(drive.config.node_id, self)
        node._write_callbacks.remove(node.nmt.on_write)
        node.nmt = nmt
        node.add_write_callback(nmt.on_write)

    # ---------------------------------------------------------------- watchdog
    def communication(self) -> None:
        """A frame from the master arrived: restart the watchdog."""
        d = self.drive
        if d.watchdog_s is not None and d.world is not None:
            d.timers.set("watchdog", d.now() + d.watchdog_s, self._watchdog_expired)

    def _watchdog_expired(self) -> None:
        d = self.drive
        if d.power_on():
            logger.info("Communication watchdog: no request for %.3g s", d.watchdog_s)
            d.fault(COMMUNICATION_ERROR_CODE)

    # ---------------------------------------------------------------- producer
    def start_heartbeat(self, period_ms: int) -> None:
        """0x1017 producer heartbeat time [ms]; 0 stops it."""
        d = self.drive
        d.timers.cancel("heartbeat")
        if period_ms > 0 and d.world is not None:
            self._period_s = period_ms * 1e-3
            d.timers.set("heartbeat", d.now() + self._period_s, self._send_heartbeat)

    def _send_heartbeat(self) -> None:
        d = self.drive
        due = d.timers.at("heartbeat")
        d.network_send(0x700 + d.config.node_id, bytes([d.node.nmt._state]))
        at = (d.now() if math.isinf(due) else due) + self._period_s
        d.timers.set("heartbeat", at, self._send_heartbeat)

    # ---------------------------------------------------------------- consumer
    def subscribe(self) -> None:
        """Listen to the heartbeat of the node 0x1016:1 names (none if its time is 0)."""
        d = self.drive
        if d.network is None:
            return
        if self._watched is not None:
            d.network.unsubscribe(self._watched, self._on_heartbeat)
            self._watched = None
        node_id, time_s = d.std.heartbeat_watch()
        d.timers.cancel("heartbeat consumer")
        if time_s > 0 and node_id:
            self._watched = 0x700 + node_id
            d.network.subscribe(self._watched, self._on_heartbeat)

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        _, time_s = self.drive.std.heartbeat_watch()
        self.last_heartbeat_s = float(timestamp)
        if time_s > 0:
            self.drive.timers.set("heartbeat consumer", timestamp + time_s, self._lost)

    def record(self, sub: int) -> float | None:
        """0x2FF1: 1 last heartbeat received, 2 last loss reaction, 3 now [s, world time]."""
        return {1: self.last_heartbeat_s, 2: self.loss_s, 3: self.drive.now()}.get(sub)

    def _lost(self) -> None:
        """The watched node's heartbeat did not come in time: EMCY 0x8130, then 0x6007."""
        d = self.drive
        action = d.std.abort_connection
        self.loss_s = d.now()
        logger.info("Heartbeat of the master lost; abort connection option %d", action)
        d.emcy(COMMUNICATION_ERROR_CODE, 0x11)
        if action == 1:
            d.fault(COMMUNICATION_ERROR_CODE)
        elif action == 2 and d.state is not State.FAULT:
            d.set_state(State.SWITCH_ON_DISABLED)
        elif action == 3 and d.state is State.OPERATION_ENABLED:
            d.set_state(State.QUICK_STOP_ACTIVE)
