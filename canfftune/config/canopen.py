"""``[canopen]``: how the tool behaves as a guest on the drive's bus (all keys optional).

- ``tool_node_id`` (127 = 0x7F): the node id of the tool's heartbeat (0x700 + id); no other
  node may use it;
- ``heartbeat_ms`` (50): the tool's heartbeat period, and the drive's (0x1017) for the run;
- ``heartbeat_timeout_ms`` (at least twice the period; default from the bit rate, see
  :func:`heartbeat_timeout_ms_for`: 150 ms at 500 kbit/s and 1 Mbit/s, at least 1 s where a
  thread sends the tool's heartbeat): no heartbeat for this long is a loss: the drive's
  consumer time (0x1016) for the tool, and the tool's for the drive;
- ``listen_s`` (0.5): how long the tool listens before it sends anything but SDO requests;
- ``store`` (``"application"``): what ``--store`` saves (0x1010): ``"application"`` (sub 3),
  ``"communication"`` (2), ``"all"`` (1), or a manufacturer-specific subindex 4..127;
- ``store_timeout_s`` (5.0): how long the store request may take to be answered (flash);
- ``emcy_warning_mask`` (0x08): error-register bits (0x1001) an EMCY may have and still be a
  warning (0x08: temperature; bit 0, generic error, never).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

from .tables import Table

#: ``--sync``: the tool produces SYNC itself, or paces on the SYNC another producer sends
SyncMode = Literal["own", "external"]
SYNC_MODES: tuple[SyncMode, ...] = ("own", "external")

#: what 0x1010 saves, by name (CiA 301); a manufacturer group is its subindex 4..127
StoreName = Literal["all", "communication", "application"]
STORE_SUBINDEX: dict[StoreName, int] = {"all": 1, "communication": 2, "application": 3}
#: the default node id of the tool on the bus (the highest: masters usually take it)
TOOL_NODE_ID = 127
#: how long one sub-block of an SDO block transfer holds the bus [bits]: 127 frames of 8 bytes,
#: each at most 135 bits with its stuff bits and the intermission; a heartbeat (the lowest
#: priority of the two parties, or queued behind the segments in the drive) waits that long
SUB_BLOCK_BITS = 127 * 135
#: the bit rate assumed when none is known [bit/s] (the slowest in common use on machines)
ASSUMED_BITRATE = 125_000


#: the least loss time [ms] when the tool's heartbeat is sent by a thread of its process (no
#: kernel or simulated timer): a loaded host delays it (measured: 344 ms over python-can-remote
#: on a 2-core machine at load 4.5)
THREAD_TIMED_TIMEOUT_MS = 1000


def heartbeat_timeout_ms_for(
    period_ms: int, bitrate: int | None, thread_timed: bool = False
) -> int:
    """The default heartbeat loss time [ms] for a period [ms] at a bit rate [bit/s] (None:
    :data:`ASSUMED_BITRATE`): the period plus twice the longest hold of the bus by a sub-block
    plus 20 ms, at least three periods and 150 ms (1 Mbit/s: 150 ms; 250 kbit/s: 208 ms;
    125 kbit/s: 345 ms at 50 ms); at least :data:`THREAD_TIMED_TIMEOUT_MS` if
    ``thread_timed``."""
    hold_ms = SUB_BLOCK_BITS / float(bitrate or ASSUMED_BITRATE) * 1e3
    ms = max(150, 3 * period_ms, math.ceil(period_ms + 2 * hold_ms + 20))
    return max(ms, THREAD_TIMED_TIMEOUT_MS) if thread_timed else ms


@dataclass(frozen=True)
class CanopenSettings:
    """``[canopen]`` (module docstring): the tool's node id, the heartbeat period and loss time
    [ms] (0: from the bit rate, :meth:`resolved`), the listening time [s], the 0x1010
    subindex ``--store`` writes and its answer timeout [s], the error-register bits of an EMCY
    that is only a warning."""

    tool_node_id: int = TOOL_NODE_ID
    heartbeat_ms: int = 50
    heartbeat_timeout_ms: int = 0
    listen_s: float = 0.5
    store_subindex: int = STORE_SUBINDEX["application"]
    store_timeout_s: float = 5.0
    emcy_warning_mask: int = 0x08

    @property
    def heartbeat_s(self) -> float:
        """The heartbeat period [s]."""
        return self.heartbeat_ms * 1e-3

    def resolved(self, bitrate: int | None, thread_timed: bool = False) -> CanopenSettings:
        """The settings with the heartbeat loss time set, if it is 0, from ``bitrate`` [bit/s]
        and whether a thread sends the tool's heartbeat (:func:`heartbeat_timeout_ms_for`)."""
        if self.heartbeat_timeout_ms:
            return self
        ms = heartbeat_timeout_ms_for(self.heartbeat_ms, bitrate, thread_timed)
        return dataclasses.replace(self, heartbeat_timeout_ms=ms)

    @property
    def heartbeat_timeout_s(self) -> float:
        """The heartbeat loss time [s]."""
        return self.heartbeat_timeout_ms * 1e-3


def store_subindex(value: object) -> int | None:
    """The 0x1010 subindex of a group name or a manufacturer subindex 4..127 (None: neither)."""
    if isinstance(value, str):
        if value in STORE_SUBINDEX:
            return STORE_SUBINDEX[value]
        value = int(value) if value.isdigit() else value
    if isinstance(value, int) and not isinstance(value, bool) and 4 <= value <= 127:
        return value
    return None


def store_group_name(subindex: int) -> str:
    """How messages name a 0x1010 subindex."""
    names = {v: k for k, v in STORE_SUBINDEX.items()}
    return names.get(subindex, f"manufacturer group {subindex}")


def canopen_settings(t: Table | None) -> CanopenSettings:
    """Validate ``[canopen]`` (None: the defaults)."""
    if t is None:
        return CanopenSettings()
    d = CanopenSettings()
    store_raw = t.raw("store", "application")
    sub = store_subindex(store_raw)
    if sub is None:
        raise t.fail(
            "store",
            f"= {store_raw!r}: expected application, communication, all or a "
            "manufacturer-specific 0x1010 subindex 4..127",
        )
    period = t.integer("heartbeat_ms", 10, 10_000, d.heartbeat_ms)
    s = CanopenSettings(
        tool_node_id=t.integer("tool_node_id", 1, 127, d.tool_node_id),
        heartbeat_ms=period,
        heartbeat_timeout_ms=t.integer("heartbeat_timeout_ms", 2 * period, 65_535, 0)
        if t.has("heartbeat_timeout_ms")
        else 0,
        listen_s=t.number("listen_s", 0.05, 60.0, default=d.listen_s),
        store_subindex=sub,
        store_timeout_s=t.number("store_timeout_s", 0.5, 600.0, default=d.store_timeout_s),
        emcy_warning_mask=t.integer("emcy_warning_mask", 0, 0xFE, d.emcy_warning_mask),
    )
    if s.emcy_warning_mask & 0x01:
        raise t.fail(
            "emcy_warning_mask", "bit 0 (generic error) is set: an error is never a warning"
        )
    t.done()
    return s
