"""Who else is on the bus: a listener that sees every frame the tool receives (never its own:
an echo of a frame the tool sent, ``is_rx`` False, is skipped), what it saw while the tool
listened (:class:`Survey`), and the alarm of a run when another master starts talking to the
drive.

What counts, by COB-ID (CiA 301 predefined connection set):

- a SYNC producer: frames of 0 or 1 data bytes on a SYNC COB-ID (0x080, or the one the profile
  configures), with their rate;
- an NMT master: NMT commands (0x000) and node-guarding requests (remote frames on 0x700 + id);
- another SDO client of the drive: requests on 0x600 + the drive's node id (two clients on one
  SDO channel break each other's transfers);
- the tool's node id in use: heartbeat, EMCY or SDO frames of that node (0x700/0x080/0x580 + id);
- other nodes: heartbeats of other node ids (for the summary only).

:func:`watch_of` gives the watch of a network opened by :func:`canfftune.bus.guest.guest_network`
(or one that sees nothing, for a plain ``canopen.Network``).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import can

#: the predefined SYNC COB-ID (CiA 301)
SYNC_COB_ID = 0x080
NMT_COB_ID = 0x000
_NMT_COMMANDS = {
    0x01: "start",
    0x02: "stop",
    0x80: "pre-operational",
    0x81: "reset node",
    0x82: "reset communication",
}


@dataclass(frozen=True)
class SyncSeen:
    """SYNC frames of another producer: COB-ID, how many, their rate [Hz] (0: only one)."""

    cob_id: int
    count: int
    rate_hz: float

    def describe(self) -> str:
        """``COB-ID 0x080 at 500 Hz``."""
        rate = f"at {self.rate_hz:.4g} Hz" if self.rate_hz > 0 else "once"
        return f"COB-ID 0x{self.cob_id:03X} {rate}"


@dataclass(frozen=True)
class ExternalSync:
    """The SYNC another producer sends, for ``--sync external``: COB-ID and period [s]."""

    cob_id: int
    period_s: float


@dataclass(frozen=True)
class Survey:
    """What the tool heard while it listened ``listened_s`` [s] before sending anything but
    SDO requests (module docstring): SYNC producers, NMT commands ``(command, node)``, nodes
    being guarded, SDO requests to the watched drives by another client, frames of the tool's
    node id, and the node ids whose heartbeat it heard."""

    listened_s: float
    syncs: tuple[SyncSeen, ...] = ()
    nmt: tuple[tuple[int, int], ...] = ()
    guarded: tuple[int, ...] = ()
    foreign_sdo: tuple[int, ...] = ()
    tool_id_frames: tuple[int, ...] = ()
    heartbeats: tuple[int, ...] = ()

    @property
    def nmt_master(self) -> str | None:
        """What showed another NMT master (None: nothing did)."""
        if self.nmt:
            cmd, node = self.nmt[0]
            name = _NMT_COMMANDS.get(cmd, f"0x{cmd:02X}")
            to = "all nodes" if node == 0 else f"node {node}"
            more = f" (and {len(self.nmt) - 1} more)" if len(self.nmt) > 1 else ""
            return f"NMT command {name} to {to} on COB-ID 0x000{more}"
        if self.guarded:
            n = self.guarded[0]
            return f"node guarding of node {n} (remote frames on 0x{0x700 + n:03X})"
        return None

    def as_dict(self) -> dict[str, Any]:
        """For the JSON report."""
        return {
            "listened_s": self.listened_s,
            "sync": [
                {"cob_id": s.cob_id, "count": s.count, "rate_hz": s.rate_hz} for s in self.syncs
            ],
            "nmt": [{"command": c, "node": n} for c, n in self.nmt],
            "guarded": list(self.guarded),
            "foreign_sdo": list(self.foreign_sdo),
            "tool_id_frames": list(self.tool_id_frames),
            "heartbeats": list(self.heartbeats),
        }


@dataclass
class _Seen:
    """Counters of one listening window (under the watch's lock)."""

    sync: dict[int, list[float]] = field(default_factory=dict)
    nmt: list[tuple[int, int]] = field(default_factory=list)
    guarded: set[int] = field(default_factory=set)
    foreign_sdo: set[int] = field(default_factory=set)
    tool_id: set[int] = field(default_factory=set)
    heartbeats: set[int] = field(default_factory=set)


class BusWatch(can.Listener):
    """The listener of the module docstring for the drives ``drive_ids`` and the tool's
    ``tool_id``; ``sync_ids`` are the SYNC COB-IDs to look for."""

    def __init__(
        self, drive_ids: Iterable[int], tool_id: int, sync_ids: Iterable[int] = ()
    ) -> None:
        self.drive_ids = frozenset(drive_ids)
        self.tool_id = tool_id
        self.sync_ids = frozenset({SYNC_COB_ID, *sync_ids})
        self._lock = threading.Lock()
        self._seen = _Seen()
        self._run = _Seen()
        #: the runs armed (:meth:`arm`), and what, seen meanwhile, stops them
        self._users = 0
        self._flags = (False, False)

    # --- the listener ---------------------------------------------------------------------
    def on_message_received(self, msg: can.Message) -> None:
        """Count one received frame (notifier thread)."""
        if msg.is_error_frame or msg.is_extended_id or not msg.is_rx:
            return  # not is_rx: the echo of the tool's own frame (receive_own_messages)
        with self._lock:
            for seen in (self._seen, self._run):
                self._count(seen, msg)

    def _count(self, seen: _Seen, msg: can.Message) -> None:
        cob, data = msg.arbitration_id, bytes(msg.data)
        node = cob & 0x7F
        if cob in self.sync_ids and not msg.is_remote_frame and len(data) <= 1:
            seen.sync.setdefault(cob, []).append(float(msg.timestamp))
        elif cob == NMT_COB_ID and len(data) >= 2:
            seen.nmt.append((data[0], data[1]))
        elif cob & 0x780 == 0x700 and node:
            if msg.is_remote_frame:
                seen.guarded.add(node)
            elif node == self.tool_id:
                seen.tool_id.add(cob)
            else:
                seen.heartbeats.add(node)
        elif cob & 0x780 == 0x600 and node in self.drive_ids:
            seen.foreign_sdo.add(node)
        elif node == self.tool_id and cob & 0x780 in (0x080, 0x580):
            seen.tool_id.add(cob)

    def stop(self) -> None:
        """Nothing to release."""

    # --- listening ------------------------------------------------------------------------
    def listen(
        self, now: Callable[[], float], sleep_until: Callable[[float], None], seconds: float
    ) -> Survey:
        """Forget what was seen, wait ``seconds`` [s] (on the given clock functions) and return
        what was heard meanwhile."""
        with self._lock:
            self._seen = _Seen()
        start = now()
        sleep_until(start + seconds)
        with self._lock:
            seen, self._seen = self._seen, _Seen()
        return _survey(seen, now() - start)

    # --- during a run ---------------------------------------------------------------------
    def arm(self, *, produces_sync: bool, produces_nmt: bool) -> None:
        """From now on, :meth:`alarm` reports another master: another SDO client of a drive
        always, an NMT master if the tool sends NMT, a SYNC producer if it sends SYNC. Runs
        on one network (a machine's axes) arm and disarm it each."""
        with self._lock:
            if self._users == 0:
                self._run = _Seen()
                self._flags = (False, False)
            self._users += 1
            sync, nmt = self._flags
            self._flags = (sync or produces_sync, nmt or produces_nmt)

    def disarm(self) -> None:
        """One run armed it no more (the run is over or is being rolled back)."""
        with self._lock:
            self._users = max(0, self._users - 1)

    def alarm(self) -> str | None:
        """One line if, since :meth:`arm`, another master began what the run cannot share."""
        with self._lock:
            if self._users == 0:
                return None
            produces_sync, produces_nmt = self._flags
            s = _survey(self._run, 0.0)
        if s.foreign_sdo:
            n = s.foreign_sdo[0]
            return f"another SDO client talks to node {n} (requests on 0x{0x600 + n:03X}): stopped"
        if produces_nmt and s.nmt_master is not None:
            return f"another NMT master appeared ({s.nmt_master}): stopped"
        if produces_sync and s.syncs:
            return f"another SYNC producer appeared ({s.syncs[0].describe()}): stopped"
        return None


def _survey(seen: _Seen, listened_s: float) -> Survey:
    syncs = []
    for cob, times in sorted(seen.sync.items()):
        span = times[-1] - times[0] if len(times) > 1 else 0.0
        rate = (len(times) - 1) / span if span > 0 else 0.0
        syncs.append(SyncSeen(cob, len(times), rate))
    return Survey(
        listened_s=listened_s,
        syncs=tuple(syncs),
        nmt=tuple(seen.nmt),
        guarded=tuple(sorted(seen.guarded)),
        foreign_sdo=tuple(sorted(seen.foreign_sdo)),
        tool_id_frames=tuple(sorted(seen.tool_id)),
        heartbeats=tuple(sorted(seen.heartbeats)),
    )


class _Deaf(BusWatch):
    """The watch of a network that has none: it hears nothing."""

    def __init__(self) -> None:
        super().__init__((), 0)

    def on_message_received(self, msg: can.Message) -> None:
        """Hear nothing."""


def watch_of(net: Any) -> BusWatch:
    """The :class:`BusWatch` of a network from :func:`~canfftune.bus.guest.guest_network`; one
    that hears nothing for any other network."""
    watch = getattr(net, "watch", None)
    return watch if isinstance(watch, BusWatch) else _Deaf()
