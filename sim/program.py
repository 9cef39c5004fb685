"""The manufacturer program table (0x2010..0x2012) and recorder (0x2020..0x2022) of the
simulated drive: the vendor path, ``docs/drive-interface.md``.

A write of the table (0x2010) replaces it from the entry the table offset (0x2012) names on
(0, the default: the whole table), so a long table can be written in pieces.

The recorder stores each sample's selected channels in bit order, each in its format
(0x2022:1..6, one per channel bit: REAL32 by default, or a two's-complement integer of 32, 24
or 16 bits with a binary point, rounded to the nearest LSB and saturated), little-endian and
packed without padding: with every channel REAL32 the old layout. The recorder trigger
(0x2020:3) 1 starts the recording with the program and ends it with the program; 2 starts it
with the program and records the armed length, also while the drive holds the program's last
entry after its end (a stop, a fault or disabling ends it early).

:class:`ProgramTable` keeps the table, the program and recorder states and serves their
objects; the drive's loop calls :meth:`ProgramTable.after_cycle` after every cycle of a running
program (``sim/node.py``). The axis (``SimAxis``) plays the table and records.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from canopen.sdo import SdoAbortedError

from .cia402 import State

if TYPE_CHECKING:
    from .node import SimDrive

#: The manufacturer "program table" mode of operation (0x6060)
PROGRAM_MODE = -1

_ABORT_DEVICE_STATE = 0x08000022
_ABORT_OUT_OF_MEMORY = 0x05040005
_ABORT_LENGTH = 0x06070010
_ABORT_INVALID_VALUE = 0x06090030

#: 0x2022 channel format codes (low byte) -> bytes per sample; the high byte of an integer
#: format is its binary point (LSB = 2^-n of the channel's unit), at most MAX_FRACTION_BITS
FORMAT_BYTES = {0: 4, 1: 4, 2: 3, 3: 2}
MAX_FRACTION_BITS = 24
N_RECORDER_CHANNELS = 6


def pack(samples: np.ndarray, formats: list[int]) -> bytes:
    """Samples ``(count, channels)`` (float64, channel units) in the formats ``formats`` (one
    0x2022 value per column), sample-major and packed."""
    n = samples.shape[0]
    cols = []
    for k, fmt in enumerate(formats):
        code, frac = fmt & 0xFF, fmt >> 8
        size = FORMAT_BYTES[code]
        if code == 0:
            raw = samples[:, k].astype("<f4").view(np.uint8).reshape(n, 4)
        else:
            top = 2.0 ** (8 * size - 1)
            q = np.clip(np.rint(samples[:, k] * 2.0**frac), -top, top - 1)
            raw = q.astype("<i4").view(np.uint8).reshape(n, 4)[:, :size]
        cols.append(raw)
    return np.hstack(cols).tobytes() if cols else b""


class ProgramStatus(enum.IntEnum):
    """0x2011:2."""

    IDLE = 0
    RUNNING = 1
    DONE = 2
    ABORTED = 3


class RecorderStatus(enum.IntEnum):
    """0x2020:5."""

    IDLE = 0
    ARMED = 1
    RECORDING = 2
    DONE = 3


class ProgramTable:
    """Program table + recorder of one drive (module docstring)."""

    def __init__(self, drive: SimDrive) -> None:
        self.drive = drive
        self.reset()

    def reset(self) -> None:
        """Power-on state."""
        self.table = np.zeros(0, dtype="<i4")
        self.offset = 0  # 0x2012: the entry a table write starts at
        self.status = ProgramStatus.IDLE
        self.recorder_channels = 0x1F
        self.recorder_length = self.drive.config.recorder_max_samples
        self.recorder_trigger = 1
        self.recorder_status = RecorderStatus.IDLE
        self.recorder_formats = [0] * N_RECORDER_CHANNELS  # 0x2022:1..6, REAL32
        self._formats: list[int] = []  # of the recorded channels, fixed at the start
        self._recording: bytes | None = None  # the last finished recording
        self._count = 0
        self._moments = False

    @property
    def running(self) -> bool:
        return self.status is ProgramStatus.RUNNING

    # ---------------------------------------------------------------- program
    def start(self) -> None:
        """0x2011:1 = 1 (the world's lock held): plays from the next loop tick."""
        drive = self.drive
        if (
            drive.state is not State.OPERATION_ENABLED
            or drive.mode != PROGRAM_MODE
            or len(self.table) == 0
            or self.running
        ):
            raise SdoAbortedError(_ABORT_DEVICE_STATE)
        record = self.recorder_status is RecorderStatus.ARMED and self.recorder_trigger in (1, 2)
        channels = self.recorder_channels if record else 0
        samples = self.recorder_length if record else 0
        drive.axis.start_program(self.table, channels, samples, self.recorder_trigger == 2)
        self.status = ProgramStatus.RUNNING
        if record:
            self.recorder_status = RecorderStatus.RECORDING
            self._recording = None
            self._formats = [
                self.recorder_formats[b] for b in range(N_RECORDER_CHANNELS) if channels >> b & 1
            ]
        self._moments = drive.faults.plan.program_moments

    @property
    def active(self) -> bool:
        """A program runs, or its recording goes on after its end (trigger 2)."""
        return self.running or self.recorder_status is RecorderStatus.RECORDING

    def abort(self) -> None:
        """Stop a running program (status 3) and a recording: the recorder keeps what it
        has."""
        if self.running:
            self.status = ProgramStatus.ABORTED
            self.drive.axis.stop_program()
        self.finish_recording()

    def after_cycle(self) -> None:
        """After each cycle of a running program: recorder full, program end, injected
        moments; a fault of the axis is the drive's to handle."""
        drive, axis = self.drive, self.drive.axis
        if self._moments and self.running:
            drive.moments(drive.faults.cycle(int(axis.program_position)))
            if not self.running:
                return  # an injected fault stopped it
        if self.recorder_status is RecorderStatus.RECORDING and (
            axis.recording_count >= self.recorder_length
        ):
            self.finish_recording()
        if self.running and axis.program_status != 1 and not axis.fault_code:
            self.status = ProgramStatus.DONE
            if not axis.recording_after_end:
                self.finish_recording()

    def finish_recording(self) -> None:
        if self.drive.faults.plan.recorder_stall is not None:
            if self.recorder_status is RecorderStatus.RECORDING:
                self.drive.faults.count("stall")  # injected: the recorder never reports done
            return
        if self.recorder_status is RecorderStatus.RECORDING:
            samples = self.drive.axis.samples()
            self._recording, self._count = pack(samples, self._formats), len(samples)
            self.recorder_status = RecorderStatus.DONE

    def _recorder_count(self) -> int:
        if self.recorder_status is RecorderStatus.RECORDING:
            stall = self.drive.faults.plan.recorder_stall
            count = int(self.drive.axis.recording_count)
            return count if stall is None else min(count, stall)
        if self.recorder_status is RecorderStatus.DONE and self._recording is not None:
            return self._count
        return 0

    def _recorder_data(self) -> bytes:
        if self.recorder_status is RecorderStatus.RECORDING:
            return pack(self.drive.axis.samples(), self._formats)
        if self.recorder_status is RecorderStatus.DONE and self._recording is not None:
            return self._recording
        return b""

    # ---------------------------------------------------------------- SDO
    def readers(self) -> dict[int, Callable[[int], Any]]:
        return {
            0x2010: lambda sub: self.table.tobytes(),
            0x2012: lambda sub: self.offset,
            0x2011: self._read_program,
            0x2020: self._read_recorder,
            0x2021: lambda sub: self._recorder_data(),
            0x2022: self._read_format,
        }

    def writers(self) -> dict[int, Callable[[int, Any], None]]:
        return {
            0x2010: self._write_table,
            0x2012: self._write_offset,
            0x2011: self._write_program,
            0x2020: self._write_recorder,
            0x2022: self._write_format,
        }

    def check_download(self, index: int, size: int | None) -> None:
        """At the initiate request: a table that cannot fit is refused before its data."""
        if index == 0x2010 and size is not None:
            if 4 * self.offset + size > 4 * self.drive.config.program_max_samples:
                raise SdoAbortedError(_ABORT_OUT_OF_MEMORY)

    def _read_program(self, sub: int) -> int | None:
        axis = self.drive.axis
        return {
            1: int(self.running),
            2: int(self.status),
            3: len(self.table),
            4: int(axis.program_position) if self.status else 0,
        }.get(sub)

    def _read_recorder(self, sub: int) -> int | None:
        values = {
            1: self.recorder_channels,
            2: self.recorder_length,
            3: self.recorder_trigger,
            4: int(self.recorder_status in (RecorderStatus.ARMED, RecorderStatus.RECORDING)),
            5: int(self.recorder_status),
        }
        if sub == 6:
            return self._recorder_count()
        return values.get(sub)

    def _read_format(self, sub: int) -> int | None:
        return self.recorder_formats[sub - 1] if 1 <= sub <= N_RECORDER_CHANNELS else None

    def _write_format(self, sub: int, value: int) -> None:
        if not 1 <= sub <= N_RECORDER_CHANNELS:
            return
        code, frac = value & 0xFF, value >> 8
        if code not in FORMAT_BYTES or frac > MAX_FRACTION_BITS or (code == 0 and frac):
            raise SdoAbortedError(_ABORT_INVALID_VALUE)
        if self.recorder_status is RecorderStatus.RECORDING:
            raise SdoAbortedError(_ABORT_DEVICE_STATE)
        self.recorder_formats[sub - 1] = value

    def _write_table(self, sub: int, data: bytes) -> None:
        if len(data) % 4:
            raise SdoAbortedError(_ABORT_LENGTH)
        if 4 * self.offset + len(data) > 4 * self.drive.config.program_max_samples:
            raise SdoAbortedError(_ABORT_OUT_OF_MEMORY)
        if self.running:
            raise SdoAbortedError(_ABORT_DEVICE_STATE)
        part = np.frombuffer(bytes(data), dtype="<i4")
        self.table = np.concatenate([self.table[: self.offset], part])

    def _write_offset(self, sub: int, value: int) -> None:
        if value > len(self.table):  # the pieces before it must be there
            raise SdoAbortedError(_ABORT_INVALID_VALUE)
        if self.running:
            raise SdoAbortedError(_ABORT_DEVICE_STATE)
        self.offset = value

    def _write_program(self, sub: int, value: int) -> None:
        if sub != 1:
            return
        if value == 1:
            self.start()
        else:
            self.abort()

    def _write_recorder(self, sub: int, value: int) -> None:
        if self.recorder_status is RecorderStatus.RECORDING and sub in (1, 2, 3):
            raise SdoAbortedError(_ABORT_DEVICE_STATE)
        if sub == 1:
            self.recorder_channels = value
        elif sub == 2:
            self.recorder_length = value
        elif sub == 3:
            self.recorder_trigger = value
        elif sub == 4:
            if value == 1:
                if self.recorder_status is RecorderStatus.RECORDING:
                    raise SdoAbortedError(_ABORT_DEVICE_STATE)
                self.recorder_status = RecorderStatus.ARMED
            else:
                if self.recorder_status is RecorderStatus.RECORDING:
                    self.finish_recording()
                self.recorder_status = RecorderStatus.IDLE
            self._recording = None
