"""Connection supervision of one drive during a run (CiA 301 heartbeat, CiA 402 0x6007).

While the axis may move, the drive watches the tool's heartbeat and quick-stops when it stops
coming, and the tool watches the drive's:

- 0x1016:n (heartbeat consumer, ``node id << 16 | ms``): a free entry (or the one that already
  watches the tool's node id) is set to the tool's node id and ``heartbeat_timeout_ms``;
- 0x6007 (abort connection option code) = 3: quick stop on a heartbeat loss (the drive holds the
  axis where it is; CiA 402's default, 1, is a fault);
- 0x1017 (producer heartbeat time) = ``heartbeat_ms``: the drive's heartbeat, which the tool
  watches: no heartbeat for ``heartbeat_timeout_ms`` is an alarm that stops the run.

:func:`plan_supervision` reads what the drive has (for the backup) and builds what the run
writes, without writing; :class:`Supervision` writes it, watches, and writes the backed-up
values back (the consumer entry first, so the drive stops watching before the tool's heartbeat
stops).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass

from ..bus.clock import Clock
from ..config.canopen import CanopenSettings
from ..config.objects import ObjectRef
from ..errors import BusError, DriveError, SdoAbort
from .node import DriveNode

HEARTBEAT_CONSUMER = 0x1016
HEARTBEAT_PRODUCER = 0x1017
ABORT_CONNECTION = 0x6007
#: 0x6007: quick stop (CiA 402)
ABORT_QUICK_STOP = 3
#: the names of the run's settings in a backup (``run_settings``)
SETTING_NAMES = ("heartbeat_consumer", "abort_connection", "heartbeat_producer")


@dataclass(frozen=True)
class Setting:
    """One object the run sets for its duration: its name, where it is, the value the run
    writes and the value the drive had (backed up, written back after the run)."""

    name: str
    ref: ObjectRef
    value: int
    old: int


@dataclass(frozen=True)
class SupervisionPlan:
    """What :class:`Supervision` writes, in this order, and the notes about what it found."""

    settings: tuple[Setting, ...]
    notes: tuple[str, ...] = ()

    def setting(self, name: str) -> Setting:
        """The setting ``name``."""
        return next(s for s in self.settings if s.name == name)


def _consumer_entry(raw: int) -> tuple[int, int]:
    """A 0x1016 entry as (node id, ms)."""
    return (raw >> 16) & 0xFF, raw & 0xFFFF


def _entries(node: DriveNode) -> list[int]:
    """0x1016:1..n (n from 0x1016:0)."""
    what = f"reading the heartbeat consumer of node {node.node_id} (0x1016:0)"
    try:
        count = node.sdo.upload(HEARTBEAT_CONSUMER, 0, what)[0]
    except SdoAbort as err:
        raise DriveError(
            f"node {node.node_id} has no heartbeat consumer (0x1016: {err}): the tool needs one "
            "so that the drive stops the axis if the tool goes silent"
        ) from err
    return [
        node.read_u32(HEARTBEAT_CONSUMER, sub, f"reading the heartbeat consumer 0x1016:{sub}")
        for sub in range(1, count + 1)
    ]


def _pick_entry(node: DriveNode, entries: Sequence[int], tool_id: int) -> tuple[int, str | None]:
    """The 0x1016 subindex to use, and a note if it already watched the tool's node id."""
    for sub, raw in enumerate(entries, 1):
        nid, ms = _consumer_entry(raw)
        if nid == tool_id and ms:
            return sub, (
                f"0x1016:{sub} of node {node.node_id} already watched node {tool_id} before the "
                "run (a run that did not finish?); written back as found"
            )
    for sub, raw in enumerate(entries, 1):
        nid, ms = _consumer_entry(raw)
        if ms == 0 or nid == 0 or nid > 127:
            return sub, None
    used = ", ".join(
        f"0x1016:{s} node {_consumer_entry(r)[0]} {_consumer_entry(r)[1]} ms"
        for s, r in enumerate(entries, 1)
    )
    raise DriveError(
        f"node {node.node_id} has no free heartbeat consumer entry ({used or 'none'}): free one "
        "for the tool's node id"
    )


def plan_supervision(node: DriveNode, cfg: CanopenSettings) -> SupervisionPlan:
    """Read the drive's heartbeat objects and 0x6007 (nothing is written): the plan."""
    entries = _entries(node)
    sub, note = _pick_entry(node, entries, cfg.tool_node_id)
    try:
        producer = node.sdo.upload(HEARTBEAT_PRODUCER, 0, "reading the producer heartbeat 0x1017")
        option = node.sdo.upload(ABORT_CONNECTION, 0, "reading the abort connection option 0x6007")
    except SdoAbort as err:
        raise DriveError(
            f"node {node.node_id} cannot be supervised ({err}): it needs 0x1017 and 0x6007"
        ) from err
    consumer = (cfg.tool_node_id << 16) | cfg.heartbeat_timeout_ms
    settings = (
        Setting("heartbeat_producer", ObjectRef(HEARTBEAT_PRODUCER, 0, "uint16"),
                cfg.heartbeat_ms, struct.unpack_from("<H", producer.ljust(2, b"\0"))[0]),
        Setting("abort_connection", ObjectRef(ABORT_CONNECTION, 0, "int16"),
                ABORT_QUICK_STOP, struct.unpack_from("<h", option.ljust(2, b"\0"))[0]),
        Setting("heartbeat_consumer", ObjectRef(HEARTBEAT_CONSUMER, sub, "uint32"),
                consumer, entries[sub - 1]),
    )  # fmt: skip
    return SupervisionPlan(settings, () if note is None else (note,))


class Supervision:
    """The supervision of one drive (module docstring), waiting with ``clock``."""

    def __init__(
        self, node: DriveNode, plan: SupervisionPlan, cfg: CanopenSettings, clock: Clock
    ) -> None:
        self.node, self.plan, self.cfg, self.clock = node, plan, cfg, clock
        self._last: float | None = None
        self._armed = False
        self._written: list[Setting] = []

    # --- the drive's heartbeat, as the tool sees it -----------------------------------------
    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) == 1 and data[0] != 0:  # 0 is a boot-up (the node watches for that)
            self._last = self.clock.now()

    def alarm(self) -> str | None:
        """The line that stops the run once the drive's heartbeat is lost."""
        if not self._armed or self._last is None:
            return None
        age = self.clock.now() - self._last
        if age <= self.cfg.heartbeat_timeout_s:
            return None
        return (
            f"lost the heartbeat of node {self.node.node_id}: none for {age * 1e3:.0f} ms "
            f"(0x1017 = {self.cfg.heartbeat_ms} ms, loss after {self.cfg.heartbeat_timeout_ms} "
            "ms); the drive or the bus is gone"
        )

    # --- start and end ----------------------------------------------------------------------
    def start(self) -> None:
        """Write the plan, watch the drive's heartbeat (DriveError if none comes within the
        loss time), and make every exchange check it."""
        net = self.node.network
        net.subscribe(0x700 + self.node.node_id, self._on_heartbeat)
        for s in self.plan.settings:
            if s.name == "heartbeat_consumer" and s.old and s.old != s.value:
                self._write(s, 0)  # CiA 301: an entry in use is changed through 0
            self._write(s, s.value)
            self._written.append(s)
        self._last = None
        deadline = self.clock.now() + self.cfg.heartbeat_timeout_s
        while self._last is None:
            if self.clock.now() > deadline:
                raise DriveError(
                    f"node {self.node.node_id} sends no heartbeat with 0x1017 = "
                    f"{self.cfg.heartbeat_ms} ms (none within {self.cfg.heartbeat_timeout_ms} ms)"
                )
            self.clock.sleep_until(self.clock.now() + 0.005)
        self._armed = True
        self.node.add_watch(self)

    def disarm(self) -> None:
        """No more alarms (idempotent)."""
        self._armed = False
        self.node.remove_watch(self)
        try:
            self.node.network.unsubscribe(0x700 + self.node.node_id, self._on_heartbeat)
        except (KeyError, ValueError):
            pass

    def restore(self) -> list[str]:
        """Write back what :meth:`start` changed, the consumer entry first; each one even if
        another fails. Returns the objects not written back (empty: all are)."""
        self.disarm()
        failed = []
        for s in sorted(self._written, key=lambda s: SETTING_NAMES.index(s.name)):
            try:
                if s.name == "heartbeat_consumer" and s.old and s.old != s.value:
                    self._write(s, 0)
                self._write(s, s.old)
                self._written.remove(s)
            except (BusError, DriveError):
                failed.append(f"{s.name} ({s.ref})")
        return failed

    def _write(self, s: Setting, value: int) -> None:
        self.node.write_ref(s.ref, s.name, value)
