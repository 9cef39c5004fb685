"""The vendor program table and recorder objects of a drive: download a trajectory as
setpoints, arm the recorder, start and stop the program, wait for and upload the recording.

A table the drive already holds (the same setpoints downloaded last, and its program length
still says so) is not sent again: the validation move runs twice from one download. The
recorder stores each recording in the layout :mod:`.layout` plans (with a packed recorder, the
format of each channel is written first, where it changed).

Starting a program is not repeated blindly: after a lost answer the recorder tells whether the
drive started (armed -> recording/done), and the start is sent again only if it did not.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence

import numpy as np

from ..bus.sdo import TRANSPORT_ABORTS, Progress
from ..config.objects import ObjectRef, RecorderChannel
from ..errors import BusError, DriveError, SafetyLimitError, SdoAbort
from ..planning.trajectory import Trajectory
from .drive import Drive
from .layout import ChannelFormat, Layout, plan_layout
from .recording import Recording, decode_recording
from .units import FloatArray

#: a table written in pieces: about two sub-blocks of a block download each, whole entries
#: [bytes] (at 5 % frame loss one in two pieces goes through at the first attempt)
PIECE_BYTES = 1776


class ProgramStatus(enum.IntEnum):
    """The program table's status object."""

    IDLE = 0
    RUNNING = 1
    DONE = 2
    ABORTED = 3


class RecorderStatus(enum.IntEnum):
    """The recorder's status object."""

    IDLE = 0
    ARMED = 1
    RECORDING = 2
    DONE = 3


def _status_name(status: int) -> str:
    try:
        return RecorderStatus(status).name.lower()
    except ValueError:
        return "unknown"


class ProgramTable:
    """The program table and recorder of ``drive`` (module docstring)."""

    def __init__(self, drive: Drive) -> None:
        self.d = drive
        self._armed_samples: int | None = None
        self._layout: Layout | None = None
        self._loaded: bytes | None = None  # the setpoints the drive holds (sent by us)
        self._formats: dict[RecorderChannel, ChannelFormat] = {}  # written to the drive

    def table_bytes(self, traj: Trajectory) -> bytes:
        """The trajectory as int32 program-table setpoints (LSBs, relative to the start)."""
        lsb = np.rint(self.d.units.program_lsb(traj.position_rad - traj.position_rad[0]))
        if not np.all(np.isfinite(lsb)) or np.max(np.abs(lsb)) >= 2**31:
            raise SafetyLimitError(
                "the program does not fit int32 setpoints; lower "
                "program_lsb_per_count or the travel"
            )
        return lsb.astype("<i4").tobytes()

    def relative_demand(self, traj: Trajectory) -> FloatArray:
        """The demand the drive plays for ``traj``, relative to where it starts [counts]: its
        setpoints in counts."""
        lsb = np.frombuffer(self.table_bytes(traj), dtype="<i4").astype(np.float64)
        return lsb / self.d.units.program_lsb_per_count

    def holds(self, data: bytes) -> bool:
        """Whether the drive holds these setpoints already: they were the last we downloaded,
        and (if the profile maps it) its program length still counts them."""
        if data != self._loaded:
            return False
        return not self.d.has("program_length") or int(self.d.read("program_length")) == (
            len(data) // 4
        )

    def load_program(self, traj: Trajectory, progress: Progress | None = None) -> bool:
        """Download the setpoints by SDO block transfer, unless the drive holds them already
        (module docstring); True if they were sent. A drive with a table offset gets them in
        pieces of :data:`PIECE_BYTES` when the whole transfer fails on a transport error (on a
        lossy bus a long download rarely survives: a lost acknowledgement ends it), each piece
        under the SDO policy."""
        data = self.table_bytes(traj)
        if self.holds(data):
            if progress:
                progress(len(data), len(data))
            return False
        self._loaded = None
        if not self.d.has("program_offset"):
            self._write_piece(0, data, progress, None)
        else:
            try:
                self._write_piece(0, data, progress, 1)
            except BusError as err:  # lost frames, a transport abort, a frame not sent
                if isinstance(err, SdoAbort) and err.code not in TRANSPORT_ABORTS:
                    raise
                for pos in range(0, len(data), PIECE_BYTES):
                    self._write_piece(pos, data[pos : pos + PIECE_BYTES], progress, None, len(data))
        self._loaded = data
        return True

    def _write_piece(
        self,
        pos: int,
        piece: bytes,
        progress: Progress | None,
        attempts: int | None,
        total: int | None = None,
    ) -> None:
        """Setpoints from byte ``pos`` of the table on (the table offset set first, if the
        drive has one); ``attempts`` as :meth:`SdoClient.block_download`."""
        d, ref = self.d, self.d.ref("program_table")
        if d.has("program_offset"):
            d.write("program_offset", pos // 4)
        end = total or len(piece)

        def cb(done: int, _: int) -> None:
            if progress:
                progress(pos + done, end)

        what = f"downloading program_table ({len(piece)} bytes from entry {pos // 4}, {ref})"
        d.sdo.block_download(ref.index, ref.subindex, piece, what, cb, attempts=attempts)

    def arm_recorder(
        self,
        channels: Sequence[RecorderChannel],
        samples: int,
        after_end: bool = False,
        error_counts: float | None = None,
        error_lsb_counts: float | None = None,
    ) -> None:
        """Arm the recorder for ``samples`` samples of ``channels``, triggered by the start
        (``after_end``: recording also after the program ends, with the profile's
        ``full_length_trigger``); a packed recorder sizes the position error by its expected
        peak ``error_counts`` [counts] (None: not known) at ``error_lsb_counts`` [counts]
        where that is coarse enough (None: relative; :mod:`.layout`)."""
        top = self.d.profile.recorder.max_samples
        if samples > top:
            raise SafetyLimitError(
                f"the recording needs {samples} samples, the recorder holds {top}; shorten "
                "the program"
            )
        self._armed_samples = None
        d = self.d
        d.write("recorder_control", 0)
        self._layout = plan_layout(
            d.profile, channels, d.current_clamp_a, error_counts, error_lsb_counts
        )
        self._write_formats(self._layout)
        d.write("recorder_channels", d.channel_mask(tuple(channels)))
        d.write("recorder_length", samples)
        trigger = d.profile.recorder.full_length_trigger if after_end else None
        d.write("recorder_trigger", 1 if trigger is None else trigger)
        d.write("recorder_control", 1)
        self._armed_samples = samples

    def _write_formats(self, layout: Layout) -> None:
        """A packed recorder: each channel's format object, where it differs from what was
        written last (the channel at bit b is the object after the first by b subindices)."""
        prof = self.d.profile
        if prof.recorder.packing != "packed":
            return
        base = self.d.ref("recorder_format")
        for c, f in zip(layout.channels, layout.formats, strict=True):
            if self._formats.get(c) == f:
                continue
            ref = ObjectRef(base.index, base.subindex + prof.recorder.bits[c], base.type)
            self._formats.pop(c, None)
            self.d.write_ref(ref, f"recorder_format of {c}", f.code(prof.recorder.formats))
            self._formats[c] = f

    def set_table_mode(self) -> None:
        """Modes of operation (0x6060) = the profile's program-table mode."""
        self.d.write("modes_of_operation", self.d.profile.drive.table_mode)

    def _started(self) -> bool | None:
        """After a lost answer to the start: True if the recorder says it started, False if it
        is still armed, None if it says something else."""
        status = int(self.d.read("recorder_status"))  # a BusError: nobody can tell
        if status in (RecorderStatus.RECORDING, RecorderStatus.DONE):
            return True
        return False if status == RecorderStatus.ARMED else None

    def start_program(self) -> None:
        """Start the program table (module docstring: never sent twice blindly)."""
        self.d.write("program_control", 1, idempotent=False, took_effect=self._started)

    def stop_program(self) -> None:
        """Stop the program table."""
        self.d.write("program_control", 0)

    def program_status(self) -> int:
        """The program status (see :class:`ProgramStatus`)."""
        return int(self.d.read("program_status"))

    def wait_recorder(self, due_s: float | None = None) -> int:
        """After the program ended: wait (``recorder_timeout_s`` from ``due_s``, the time [s
        of the clock] it should be done, slept until first) for the recorder to report "done"
        with the samples it was armed for; returns its sample count."""
        d, clock = self.d, self.d.clock
        if due_s is not None:
            clock.sleep_until(due_s)
        deadline = clock.now() + d.recorder_timeout_s
        while True:
            status = int(d.read("recorder_status"))
            count = int(d.read("recorder_count"))
            if status == RecorderStatus.DONE:
                break
            if clock.now() > deadline:
                want = f" of {self._armed_samples}" if self._armed_samples else ""
                raise DriveError(
                    f"the recorder did not finish: status {status} "
                    f"({_status_name(status)}), {count}{want} "
                    f"samples {d.recorder_timeout_s:g} s after the program "
                    "ended"
                )
            clock.sleep_until(clock.now() + 0.005)
        if self._armed_samples is not None and count != self._armed_samples:
            raise DriveError(
                f"the recorder holds {count} samples, {self._armed_samples} were "
                "armed; the recording is incomplete"
            )
        return count

    def layout(self, channels: Sequence[RecorderChannel]) -> Layout:
        """The layout of a recording of ``channels``: the one the recorder was armed with, else
        as :func:`~.layout.plan_layout` plans it."""
        layout = self._layout
        if layout is None or set(layout.channels) != set(channels):
            layout = plan_layout(self.d.profile, channels, self.d.current_clamp_a)
        return layout

    def sample_bytes(self, channels: Sequence[RecorderChannel]) -> int:
        """Bytes per sample of a recording of ``channels`` (:meth:`layout`)."""
        return self.layout(channels).sample_bytes

    def read_recording(
        self,
        channels: Sequence[RecorderChannel],
        progress: Progress | None = None,
        due_s: float | None = None,
    ) -> Recording:
        """Upload the recorder's data once it is complete (see :meth:`wait_recorder`);
        columns in drive units (in the layout the recorder was armed with)."""
        data = self.upload_recording(channels, progress, due_s)
        return decode_recording(self.layout(channels), self.d.units.fs_hz, data)

    def upload_recording(
        self,
        channels: Sequence[RecorderChannel],
        progress: Progress | None = None,
        due_s: float | None = None,
    ) -> bytes:
        """The recorder's data bytes once it is complete (see :meth:`wait_recorder`), whole
        samples of :meth:`layout`."""
        layout = self.layout(channels)
        count = self.wait_recorder(due_s)
        ref = self.d.ref("recorder_data")
        size = count * layout.sample_bytes
        data = self.d.sdo.block_upload(
            ref.index, ref.subindex, f"uploading recorder_data ({ref})", size, progress
        )
        if len(data) != size:
            raise DriveError(
                f"recorder data is {len(data)} bytes, {count} samples of "
                f"{len(layout.channels)} channels ({layout.sample_bytes} bytes each) are {size}"
            )
        return bytes(data)
