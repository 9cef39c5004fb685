"""Re-identifying a run from its bus log, offline (``canfftune identify --bus-log FILE``).

The table path's recording is in the log whole: the recorder's data came up as one SDO block
upload of ``recorder_data`` (:func:`canfftune.bus.replay.sdo_transfers` reassembles it and checks
its CRC), and the channel mask the tool wrote to ``recorder_channels`` before it says what the
columns are; on a packed recorder the format codes it wrote to the channels' format objects say
how each column is stored (:func:`canfftune.drive.layout.logged_layout`). The identification
recording is the first upload whose channels include a current and the velocity (the probe
move records no velocity: :mod:`.probe`); it is identified with the run's
settings from the same bytes. Where the run rebuilt the position actual from the table it sent
and the drive's position error (a packed recorder), the log's table download is not decoded
here: the drive's velocity column is used instead of the position's difference, and the result
agrees with the run's to ~2e-8 (relative), not bit for bit.

A CSP run's recording is the drive's TPDOs, sampled at SYNC; re-identifying it needs the
stream's cycle bookkeeping and is not done here yet (the CSP path's issue).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import cast

from ..bus.replay import Transfer, read_log, sdo_transfers
from ..config.objects import RecorderChannel
from ..config.profile import Profile
from ..drive.layout import logged_layout
from ..drive.recording import Recording, channels_of, decode_recording, to_trace
from ..drive.units import DriveUnits
from ..errors import IdentificationError, TraceError
from ..traces.trace import Trace


@dataclass(frozen=True)
class LoggedRecording:
    """One recording found in a bus log: when its upload started [s, the log's time base], its
    channels and the data in drive units."""

    t_s: float
    channels: tuple[str, ...]
    recording: Recording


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
    transfers = sdo_transfers(read_log(path), profile.drive.node_id)
    out: list[LoggedRecording] = []
    mask: int | None = None
    codes: dict[RecorderChannel, int] = {}  # the format codes written (packed recorder)
    for t in transfers:
        key = (t.index, t.subindex)
        if t.kind == "download" and key == (rec.index, rec.subindex):
            mask = int.from_bytes(t.data, "little")
        elif t.kind == "download" and key in bits:
            codes[bits[key]] = int.from_bytes(t.data, "little")
        elif t.kind == "upload" and key == (data_ref.index, data_ref.subindex):
            out.append(_recording(profile, path, t, mask, codes))
    return out


def _recording(
    profile: Profile,
    path: Path,
    t: Transfer,
    mask: int | None,
    codes: dict[RecorderChannel, int],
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
    return LoggedRecording(t.t_s, channels, decode_recording(layout, fs_hz, t.data))


def identification_trace(profile: Profile, path: Path, found: Sequence[LoggedRecording]) -> Trace:
    """The SI trace of the identification recording (the first with a current and the velocity
    channel: the probe's has no velocity)."""
    for r in found:
        if any(c.startswith("current") for c in r.channels) and "velocity_actual" in r.channels:
            meta = {"drive": profile.drive.name, "profile": profile.path, "bus_log": str(path)}
            return to_trace(r.recording, DriveUnits.from_profile(profile), meta)
    raise TraceError(
        f"{path}: no identification recording of node {profile.drive.node_id} in the log "
        f"({len(found)} recordings without a current channel)"
    )
