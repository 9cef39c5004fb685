"""The program-table path: the drive plays the setpoints itself, one per cycle, and records.

Download the program table, arm the recorder, enable, start, poll until the program is done (a
fault, a state change or a timeout stops it), upload the recording. The poll loop waits with an
injectable :class:`~canfftune.bus.clock.Clock`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..bus.clock import MONOTONIC, Clock
from ..config.objects import ObjectRef
from ..drive.cia402 import Cia402State
from ..drive.drive import Drive
from ..drive.gains import DriveGains, GainStore
from ..drive.recording import Recording
from ..drive.settings import Setting, restore_settings
from ..drive.table import ProgramStatus, ProgramTable
from ..drive.units import DriveUnits
from ..errors import DriveError
from ..identify.current_loop import CurrentLoop
from ..identify.refine import FeedforwardBasis
from ..identify.signals import FloatArray
from ..planning.trajectory import Trajectory
from .path import Move, Reporter, demand_basis


@dataclass(frozen=True)
class Polling:
    """How the table path waits for its program: a poll every ``poll_s`` [s]; a run may take
    ``timeout_factor`` times its program plus ``timeout_margin_s`` [s] before it counts as
    stuck."""

    poll_s: float = 0.02
    timeout_factor: float = 3.0
    timeout_margin_s: float = 5.0


def table_basis(
    table_lsb: FloatArray, units: DriveUnits, lead_s: float, loop: CurrentLoop
) -> FeedforwardBasis:
    """The feedforward basis of a program table (setpoints in LSBs, relative to the start) as
    the drive plays it (docs/drive-interface.md): central differences of the setpoints, the
    ends held, ``lead_s`` [s] ahead, through the current loop ``loop``."""
    fs = units.fs_hz
    p = np.asarray(table_lsb, dtype=np.float64) / (
        units.counts_per_rad * units.program_lsb_per_count
    )
    padded = np.concatenate([p[:1], p, p[-1:]])
    vel = 0.5 * (padded[2:] - padded[:-2]) * fs
    acc = (padded[2:] - 2.0 * padded[1:-1] + padded[:-2]) * fs * fs
    return demand_basis(acc, vel, fs, lead_s, loop)


class TablePath:
    """Program table + recorder (module docstring), polling as ``polling`` says, waiting with
    ``clock``."""

    def __init__(
        self, drive: Drive, polling: Polling | None = None, clock: Clock = MONOTONIC
    ) -> None:
        self.d = drive
        self.table = ProgramTable(drive)
        self.polling = polling or Polling()
        self.clock = clock
        self._gains = DriveGains(drive)

    @property
    def gains(self) -> GainStore:
        """The drive's own gain objects."""
        return self._gains

    def stats(self) -> Sequence[Mapping[str, Any]]:
        """Nothing to report: the drive records by itself."""
        return ()

    def feedforward_basis(
        self, traj: Trajectory, lead_s: float, loop: CurrentLoop
    ) -> FeedforwardBasis:
        """The drive's own feedforward inputs (docs/drive-interface.md): central differences of
        the setpoints as downloaded (quantised to the table's LSB), the ends held, ``lead_s``
        [s] ahead by linear interpolation; see
        :meth:`~canfftune.motion.path.AppliesFeedforward.feedforward_basis`."""
        lsb = np.frombuffer(self.table.table_bytes(traj), dtype="<i4").astype(np.float64)
        return table_basis(lsb, self.d.units, lead_s, loop)

    def stop(self) -> None:
        """Stop the program table."""
        self.table.stop_program()

    def settings(self) -> Sequence[tuple[str, ObjectRef]]:
        """A run switches the mode of operation to the program table's."""
        return [("modes_of_operation", self.d.ref("modes_of_operation"))]

    def preflight(self, bitrate_bit_s: int | None, ui: Reporter) -> None:
        """Nothing to check before motion: the drive plays its table by itself."""

    def restore(self, settings: Sequence[Setting]) -> list[str]:
        """Write the settings back (the drive is disabled by then)."""
        return restore_settings(self.d, settings)

    def play(self, move: Move, ui: Reporter) -> Recording:
        """Download, arm, enable, start, wait, upload (module docstring)."""
        d, table = self.d, self.table
        traj, channels, label = move.traj, move.channels, move.label
        n = traj.position_rad.size
        ui.step(f"{label}: downloading {n} setpoints")
        cb = ui.progress(f"download {label}", n * 4, "B")
        try:
            table.load_program(traj, cb)
        finally:
            ui.end_progress()
        table.arm_recorder(channels, n)
        table.set_table_mode()
        if move.fresh:
            d.disable()
        d.enable()
        table.start_program()
        self._wait(traj, label, ui)
        cb = ui.progress(f"upload {label}", n * 4 * len(channels), "B")
        try:
            return table.read_recording(channels, cb)
        finally:
            ui.end_progress()

    def _wait(self, traj: Trajectory, label: str, ui: Reporter) -> None:
        """Poll until the program is done; a fault, a state change or a timeout stops it."""
        clock, n = self.clock, traj.position_rad.size
        p = self.polling
        limit_s = traj.duration_s * p.timeout_factor + p.timeout_margin_s
        deadline = clock.now() + limit_s
        cb = ui.progress(f"run {label}", n, "cycles")
        try:
            while not self._poll(label, cb, n):
                if clock.now() > deadline:
                    raise DriveError(
                        f"the {label} did not finish within {limit_s:.1f} s "
                        f"(program {traj.duration_s:.2f} s)"
                    )
                clock.sleep_until(clock.now() + p.poll_s)
            cb(n, n)
        finally:
            ui.end_progress()

    def _poll(self, label: str, cb: Callable[[float, float], None], n: int) -> bool:
        """One poll: True once the program is done; DriveError if it cannot finish."""
        d = self.d
        status = self.table.program_status()
        st = d.state()
        if status == ProgramStatus.DONE:
            return True
        if status == ProgramStatus.ABORTED or st.faulted:
            raise DriveError(
                f"drive faulted during the {label} (state {st.value}, error code "
                f"0x{d.error_code():04X}); check the following-error window "
                "and the program"
            )
        if status != ProgramStatus.RUNNING:
            raise DriveError(
                f"program status {status} during the {label}: the drive did not start it"
            )
        if st is not Cia402State.OPERATION_ENABLED:
            raise DriveError(f"drive left Operation Enabled ({st.value}) during the {label}")
        if d.has("program_position"):
            cb(float(d.read("program_position")), n)
        return False
