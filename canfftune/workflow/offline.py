"""Re-identifying a run from its bus log, offline (``canfftune identify --bus-log FILE``).

The table path's recording is in the log whole: the recorder's data came up as one SDO block
upload of ``recorder_data`` (:func:`canfftune.bus.replay.sdo_transfers` reassembles it and checks
its CRC), and the channel mask the tool wrote to ``recorder_channels`` before it says what the
columns are; on a packed recorder the format codes it wrote to the channels' format objects say
how each column is stored (:func:`canfftune.drive.layout.logged_layout`). The identification
recording is the test program's: the last recording of the second program table recorded with
the measured current and a position (the probe's is the first; the holding current records no
position: :mod:`.limits`, :mod:`.probe`), identified with the run's settings from the same
bytes, and with the current loop from the probe's bytes where the run took it from there
(:mod:`.moves`). Where the run rebuilt the position actual from the table it sent and the
drive's position error, the position is rebuilt here from the last table the log downloads
before the recording (``program_table``, a block download, in pieces after ``program_offset``
on a lossy bus): relative to the start demand, which is not in the log and which the fit (the
position's difference) does not see.

A CSP run's recording is the drive's TPDOs, sampled at SYNC; re-identifying it needs the
stream's cycle bookkeeping and is not done here yet (the CSP path's issue).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np

from ..bus.replay import Transfer, read_log, sdo_transfers
from ..config.objects import RecorderChannel
from ..config.profile import Profile
from ..drive.layout import logged_layout
from ..drive.recording import Recording, channels_of, decode_recording, to_trace
from ..drive.units import DriveUnits
from ..errors import IdentificationError, TraceError
from ..traces.trace import Trace
from .analysis import probe_current_loop
from .moves import ident_metadata


@dataclass(frozen=True)
class LoggedRecording:
    """One recording found in a bus log: when its upload started [s, the log's time base], its
    channels, the data in drive units, and which program table the drive held (the count of
    whole-table downloads before it: a move run again in full plays the table it holds)."""

    t_s: float
    channels: tuple[str, ...]
    recording: Recording
    table: int = 0


def logged_recordings(profile: Profile, path: Path) -> list[LoggedRecording]:
    """Every complete recording of ``profile``'s drive in the bus log at ``path``."""
    if profile.drive.motion != "table":
        raise IdentificationError(
            f"{profile.path}: re-identifying from a bus log needs the program-table path; "
            "a CSP run's TPDOs cannot be re-assembled offline yet"
        )
    rec, data_ref = profile.objects["recorder_channels"], profile.objects["recorder_data"]
    fmt_ref = profile.objects.get("recorder_format")
    bits = (
        {}
        if fmt_ref is None
        else {(fmt_ref.index, fmt_ref.subindex + b): c for c, b in profile.recorder.bits.items()}
    )
    table_ref, offset_ref = profile.objects["program_table"], profile.objects.get("program_offset")
    transfers = sdo_transfers(read_log(path), profile.drive.node_id)
    out: list[LoggedRecording] = []
    mask: int | None = None
    codes: dict[RecorderChannel, int] = {}  # the format codes written (packed recorder)
    table, offset = b"", 0  # the setpoints the drive holds, the entry the next piece goes to
    tables = 0  # whole tables downloaded so far (a first piece starts one)
    for t in transfers:
        key = (t.index, t.subindex)
        if t.kind == "download" and key == (rec.index, rec.subindex):
            mask = int.from_bytes(t.data, "little")
        elif t.kind == "download" and key in bits:
            codes[bits[key]] = int.from_bytes(t.data, "little")
        elif t.kind == "download" and offset_ref and key == (offset_ref.index, offset_ref.subindex):
            offset = int.from_bytes(t.data, "little")
        elif t.kind == "download" and key == (table_ref.index, table_ref.subindex):
            tables += offset == 0
            table, offset = table[: 4 * offset] + bytes(t.data), 0
        elif t.kind == "upload" and key == (data_ref.index, data_ref.subindex):
            found = _recording(profile, path, t, mask, codes, table)
            out.append(dataclasses.replace(found, table=tables))
    return out


def _with_position(rec: Recording, profile: Profile, table: bytes) -> Recording:
    """``rec`` with the position actual rebuilt from its position error and the ``table`` the
    drive played (module docstring), where it has the error but no position; the samples past
    the table's end hold its last entry."""
    cols = rec.channels
    if "position_error" not in cols or "position_actual" in cols or len(table) < 4:
        return rec
    rel = np.frombuffer(table[: len(table) // 4 * 4], dtype="<i4").astype(np.float64)
    rel /= profile.scaling.program_lsb_per_count
    n = cols["position_error"].size
    demand = np.concatenate([rel, np.full(max(n - rel.size, 0), rel[-1])])[:n]
    return Recording(rec.fs_hz, {**cols, "position_actual": demand - cols["position_error"]})


def _recording(
    profile: Profile,
    path: Path,
    t: Transfer,
    mask: int | None,
    codes: dict[RecorderChannel, int],
    table: bytes,
) -> LoggedRecording:
    if not t.crc_ok:
        raise TraceError(f"{path}: the recording uploaded at {t.t_s:.3f} s fails its CRC")
    if mask is None:
        raise TraceError(
            f"{path}: a recording at {t.t_s:.3f} s without the channel mask written before it"
        )
    channels = channels_of(profile.recorder, mask)
    packed = profile.recorder.packing == "packed"
    layout = logged_layout(
        profile, cast(tuple[RecorderChannel, ...], channels), codes if packed else {}
    )
    fs_hz = profile.scaling.fs_hz
    rec = _with_position(decode_recording(layout, fs_hz, t.data), profile, table)
    return LoggedRecording(t.t_s, channels, rec)


def _positioned(r: LoggedRecording) -> bool:
    """A recording of the measured current along a move (the hold has no position)."""
    has_position = any(c in r.channels for c in ("position_actual", "position_error"))
    return "current_actual" in r.channels and has_position


def _probe_metadata(
    probe: LoggedRecording, units: DriveUnits, meta: dict[str, str]
) -> dict[str, str]:
    """The current loop the run took from the probe's recording, as trace metadata."""
    trace = to_trace(probe.recording, units, meta)
    return ident_metadata(probe_current_loop(trace, units.fs_hz))


def identification_trace(profile: Profile, path: Path, found: Sequence[LoggedRecording]) -> Trace:
    """The SI trace of the identification recording: the last recording of the second program
    table whose recordings hold the measured current along a move (the first such table is
    the probe's; the hold records no position; the last of a table: a move whose error left its
    format is recorded again in full). Where it has no current command, the run took the
    current loop from the probe's recording (:mod:`.moves`): so does this, into the trace's
    metadata."""
    last: dict[int, LoggedRecording] = {}
    for r in found:
        if _positioned(r):
            last[r.table] = r
    moves = list(last.values())
    if len(moves) < 2:
        raise TraceError(
            f"{path}: no identification recording of node {profile.drive.node_id} in the log "
            f"({len(found)} recordings, {len(moves)} tables recorded with the measured current "
            "and a position: the probe's and the test program's are needed)"
        )
    units = DriveUnits.from_profile(profile)
    meta = {"drive": profile.drive.name, "profile": profile.path, "bus_log": str(path)}
    if "current_command" not in moves[1].channels and "current_command" in moves[0].channels:
        meta.update(_probe_metadata(moves[0], units, meta))
    return to_trace(moves[1].recording, units, meta)
