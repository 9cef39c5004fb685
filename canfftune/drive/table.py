"""The vendor program table and recorder objects of a drive: download a trajectory as
setpoints, arm the recorder, start and stop the program, wait for and upload the recording.

Starting a program is not repeated blindly: after a lost answer the recorder tells whether the
drive started (armed -> recording/done), and the start is sent again only if it did not.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence

import numpy as np

from ..bus.sdo import Progress
from ..config.objects import RecorderChannel
from ..errors import DriveError, SafetyLimitError
from ..planning.trajectory import Trajectory
from .drive import Drive
from .recording import Recording, decode_recording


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

    def table_bytes(self, traj: Trajectory) -> bytes:
        """The trajectory as int32 program-table setpoints (LSBs, relative to the start)."""
        lsb = np.rint(self.d.units.program_lsb(traj.position_rad - traj.position_rad[0]))
        if not np.all(np.isfinite(lsb)) or np.max(np.abs(lsb)) >= 2**31:
            raise SafetyLimitError(
                "the program does not fit int32 setpoints; lower "
                "program_lsb_per_count or the travel"
            )
        return lsb.astype("<i4").tobytes()

    def load_program(self, traj: Trajectory, progress: Progress | None = None) -> None:
        """Download the setpoints by SDO block transfer (restarted whole on a lost frame)."""
        ref = self.d.ref("program_table")
        data = self.table_bytes(traj)
        what = f"downloading program_table ({len(data)} bytes, {ref})"
        self.d.sdo.block_download(ref.index, ref.subindex, data, what, progress)

    def arm_recorder(self, channels: Sequence[RecorderChannel], samples: int) -> None:
        """Arm the recorder for ``samples`` samples of ``channels``, triggered by the start."""
        top = self.d.profile.recorder.max_samples
        if samples > top:
            raise SafetyLimitError(
                f"the recording needs {samples} samples, the recorder holds {top}; shorten "
                "the program"
            )
        self._armed_samples = None
        d = self.d
        d.write("recorder_control", 0)
        d.write("recorder_channels", d.channel_mask(tuple(channels)))
        d.write("recorder_length", samples)
        d.write("recorder_trigger", 1)
        d.write("recorder_control", 1)
        self._armed_samples = samples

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

    def wait_recorder(self) -> int:
        """After the program ended: wait (``recorder_timeout_s``) for the recorder to report
        "done" with the samples it was armed for; returns its sample count."""
        d, clock = self.d, self.d.clock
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

    def read_recording(
        self, channels: Sequence[RecorderChannel], progress: Progress | None = None
    ) -> Recording:
        """Upload the recorder's data once it is complete; columns in drive units, ordered by
        the profile's bits."""
        count = self.wait_recorder()
        ref = self.d.ref("recorder_data")
        size = count * 4 * len(channels)
        data = self.d.sdo.block_upload(
            ref.index, ref.subindex, f"uploading recorder_data ({ref})", size, progress
        )
        if len(data) != size:
            raise DriveError(
                f"recorder data is {len(data)} bytes, {count} samples of "
                f"{len(channels)} channels are {size}"
            )
        return decode_recording(self.d.profile.recorder, self.d.units.fs_hz, channels, data)
