"""The program-table path: the drive plays the setpoints itself, one per cycle, and records.

Download the program table (unless the drive holds it already), arm the recorder, enable,
start, poll until the program is done (a fault, a state change or a timeout stops it), upload
the recording. The poll loop waits with an injectable :class:`~canfftune.bus.clock.Clock`: a
poll every ``progress_s`` while the program runs, every ``poll_s`` from its expected end.

Only what the tool does not know crosses the bus. The position demand is the program the tool
sent, from the demand the drive held at the start (0x6062, read before the start): it is never
recorded once the drive has shown, in the first program of the run, that it plays the table as
sent (:class:`DemandCheck`); a position actual is recorded as the position error where the
recorder has one (actual = demand - error); channels the workflow does not use
(``Move.needed``) are left out. A profile that maps no position demand keeps recording what is
asked. A packed recorder sizes the position error by the peak the move is expected to reach
(``Move.error_rad``, :mod:`canfftune.drive.layout`); a move whose error left that range is run
again with the error recorded in full (REAL32).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..bus.clock import MONOTONIC, Clock
from ..config.objects import ObjectRef, RecorderChannel
from ..drive.cia402 import Cia402State
from ..drive.drive import Drive
from ..drive.emcy import fault_text
from ..drive.gains import DriveGains, GainStore
from ..drive.recording import Recording, decode_recording
from ..drive.settings import Setting, restore_settings
from ..drive.table import ProgramStatus, ProgramTable
from ..drive.units import DriveUnits
from ..errors import DriveError, SafetyLimitError
from ..identify.current_loop import CurrentLoop
from ..identify.refine import FeedforwardBasis
from ..identify.signals import FloatArray
from ..planning.trajectory import Trajectory
from .path import Guard, Move, Reporter, demand_basis

#: the demand check: polls in a moving phase at which the demand is compared
CHECK_POLLS = 3
#: the demand check: a position demand read (INTEGER32 counts) may be this far off [counts]
DEMAND_TOLERANCE_COUNTS = 1.0
#: the demand check: the program position may run this much off the loop rate (the drive's
#: crystal) [relative], and this many entries either side
RATE_TOLERANCE = 0.01
ENTRY_TOLERANCE = 2
#: a held lead-in keeps this many standstill entries before the motion: what the drive's
#: feedforward sees when it looks ahead on its table (the lead, up to 100 cycles on the simulated
#: drive, and the central differences)
LEAD_IN_KEEP = 128
#: a trailing standstill left to the drive keeps this many entries after the motion: what the
#: drive's central differences see behind them
TAIL_KEEP = 2


@dataclass(frozen=True)
class Polling:
    """How the table path waits for its program: a poll every ``progress_s`` [s] while it runs
    and every ``poll_s`` [s] from its expected end; a run may take ``timeout_factor`` times its
    program plus ``timeout_margin_s`` [s] before it counts as stuck."""

    poll_s: float = 0.02
    timeout_factor: float = 3.0
    timeout_margin_s: float = 5.0
    progress_s: float = 0.25


class DemandCheck:
    """That the drive plays the table as sent: one entry per loop cycle at ``fs_hz`` [Hz], the
    entry's setpoint ``rel`` [counts, relative] as its position demand, from the demand it
    held at the start: the position it stood at, ``start_actual`` [counts] (None: not known).
    The program started between ``t_sent`` and ``t_acked`` [s of the clock]. The start demand
    itself is the demand after the end less the last setpoint, so the readings during the run
    are compared at the end (:meth:`finish`); every check raises DriveError with what it
    saw."""

    def __init__(
        self,
        rel: FloatArray,
        fs_hz: float,
        t_sent: float,
        t_acked: float,
        start_actual: float | None,
    ) -> None:
        self.rel, self.fs_hz = rel, fs_hz
        self.t_sent, self.t_acked = t_sent, t_acked
        self.start_actual = start_actual
        self.readings: list[tuple[int, float, int]] = []

    @property
    def checks(self) -> int:
        """Readings taken during the run."""
        return len(self.readings)

    def moving(self, position: int) -> bool:
        """Whether the program moves around entry ``position`` (a check there can tell)."""
        lo = max(position - ENTRY_TOLERANCE, 0)
        hi = min(position + ENTRY_TOLERANCE + 1, len(self.rel))
        return hi - lo > 1 and bool(np.ptp(self.rel[lo:hi]) > 2 * DEMAND_TOLERANCE_COUNTS)

    def at_poll(self, before: tuple[float, int], demand: float, after: tuple[float, int]) -> None:
        """One reading: (time before it, program position), the position demand [counts],
        (time after it, program position); the program position is checked against the time
        now."""
        (t_a, pos_a), (t_b, pos_b) = before, after
        early = (t_a - self.t_acked) * self.fs_hz * (1 - RATE_TOLERANCE) - ENTRY_TOLERANCE
        late = (t_b - self.t_sent) * self.fs_hz * (1 + RATE_TOLERANCE) + ENTRY_TOLERANCE
        if not early <= pos_a <= pos_b <= late:
            raise DriveError(
                f"the drive does not play the program table one entry per cycle: program "
                f"position {pos_a}..{pos_b} after {t_a - self.t_acked:.3f} s at "
                f"{self.fs_hz:g} Hz (expected {max(early, 0):.0f}..{late:.0f})"
            )
        self.readings.append((pos_a, demand, pos_b))

    def finish(self, end_demand: float) -> float:
        """The position demand [counts] after the end: the start demand [counts], checked
        against where the axis stood and against every reading."""
        d0 = end_demand - float(self.rel[-1])
        tol = DEMAND_TOLERANCE_COUNTS
        if self.start_actual is not None and abs(d0 - self.start_actual) > tol + 1:
            raise DriveError(
                f"the drive does not play the program table from where the axis stands: its "
                f"demand ends at {end_demand:.0f} counts, {d0:.0f} before the table's last "
                f"setpoint, the axis stood at {self.start_actual:.0f}; remove "
                "objects.position_demand from the profile to record the demand instead"
            )
        for pos_a, demand, pos_b in self.readings:
            seg = self.rel[max(pos_a - 1, 0) : min(pos_b + 1, len(self.rel))]
            if not d0 + float(seg.min()) - tol <= demand <= d0 + float(seg.max()) + tol:
                raise DriveError(
                    f"the drive does not play the program table as sent: its position demand "
                    f"is {demand:.0f} counts at program position {pos_a}, the table gives "
                    f"{d0 + float(seg.min()):.0f}..{d0 + float(seg.max()):.0f} from the start "
                    f"demand {d0:.0f}; remove objects.position_demand from the profile to "
                    "record the demand instead"
                )
        return d0


def recorded_channels(drive: Drive, move: Move) -> tuple[RecorderChannel, ...]:
    """What the recorder records for ``move`` (module docstring)."""
    known = drive.has("position_demand")
    bits = drive.profile.recorder.bits
    out: list[RecorderChannel] = []
    for c in move.needed or move.channels:
        if c == "position_demand" and known:
            continue
        out.append(
            "position_error"
            if c == "position_actual" and known and ("position_error" in bits)
            else c
        )
    return tuple(dict.fromkeys(out))


@dataclass(frozen=True)
class Trim:
    """What of a move's trajectory the drive plays: the samples ``start`` .. ``stop`` - 1; the
    ``start`` samples before are held on the clock (``hold_s`` [s]) and the samples from
    ``stop`` on are held by the drive after the program's end (still recorded)."""

    traj: Trajectory
    start: int
    stop: int

    @property
    def hold_s(self) -> float:
        """The leading standstill held on the clock [s]."""
        return self.start / self.traj.fs_hz

    @property
    def tail(self) -> int:
        """Samples the recorder records after the program's end."""
        return len(self.traj) - self.stop

    @property
    def played(self) -> Trajectory:
        """The samples the drive plays."""
        t, a, b = self.traj, self.start, self.stop
        if (a, b) == (0, len(t)):
            return t
        return Trajectory(
            t.fs_hz, t.position_rad[a:b], t.velocity_rad_s[a:b], t.acceleration_rad_s2[a:b]
        )


def trim(move: Move, rel: FloatArray, after_end: bool) -> Trim:
    """What to play of ``move`` (setpoints ``rel``): with ``move.hold_lead_in`` the leading
    standstill but its last :data:`LEAD_IN_KEEP` samples is held instead of played (the drive
    holds its demand between enabling and the start exactly as it would play them); where the
    recorder records ``after_end``, the trailing standstill but :data:`TAIL_KEEP` samples is
    left to the drive, which holds its last entry after the end (as it would play them); a
    standstill (the holding current) is all trailing standstill."""
    n = len(move.traj)
    moving = np.flatnonzero(np.diff(rel) != 0)
    if not moving.size:
        return Trim(move.traj, 0, min(1 + TAIL_KEEP, n) if after_end else n)
    start = max(int(moving[0]) + 1 - LEAD_IN_KEEP, 0) if move.hold_lead_in else 0
    stop = min(int(moving[-1]) + 2 + TAIL_KEEP, n) if after_end else n
    return Trim(move.traj, start, stop)


def complete(rec: Recording, move: Move, demand: FloatArray | None, start: int = 0) -> Recording:
    """The recording with the channels of ``move`` the tool knows: the demand [counts], and
    the position actual from it and the position error; it begins at sample ``start`` of the
    move (:class:`Trim`)."""
    cols = dict(rec.channels)
    if demand is not None:
        if "position_demand" in move.channels:
            cols.setdefault("position_demand", demand)
        if "position_actual" in move.channels and "position_error" in cols:
            cols.setdefault("position_actual", demand - cols["position_error"])
    return Recording(rec.fs_hz, cols, rec.valid, start)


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
        self.demand_checked = False
        self._guard = Guard()  # the live limits of the move playing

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
        """Download (if needed), arm, enable, start, wait, upload; again with the error in full
        where it left the range its expected peak sized (module docstring; a run's moves go out
        and back, so the second run starts where the first did)."""
        rec = self._play(move, ui)
        if rec is None:
            ui.step(
                f"{move.label}: the following error went beyond the recorder's range for the "
                f"{move.error_rad:.3g} rad expected; running it again, the error recorded in full"
            )
            rec = self._play(dataclasses.replace(move, fresh=True, error_rad=None), ui)
        if rec is None:  # an error in full (REAL32) is never clipped
            raise DriveError(f"the {move.label}'s following error cannot be recorded")
        return rec

    def _play(self, move: Move, ui: Reporter) -> Recording | None:
        """One run of ``move`` (:meth:`play`); None if its error left the range its expected
        peak sized."""
        d, table, clock = self.d, self.table, self.clock
        after_end = d.profile.recorder.full_length_trigger is not None
        cut = trim(move, table.relative_demand(move.traj), after_end)
        traj, hold_s, label = cut.played, cut.hold_s, move.label
        self._guard = move.guard
        n = traj.position_rad.size + cut.tail
        self._download(traj, label, ui)
        channels = recorded_channels(d, move)
        per = d.units.counts_per_rad
        peak = None if move.error_rad is None else move.error_rad * per
        lsb = None if move.error_lsb_rad is None else move.error_lsb_rad * per
        table.arm_recorder(channels, n, cut.tail > 0, peak, lsb)
        table.set_table_mode()
        if move.fresh:
            d.disable()
        check = not self.demand_checked and d.has("position_demand")
        start_actual = (
            float(d.read("position_actual")) if check and d.has("position_actual") else None
        )
        d.enable()
        self._hold(hold_s, label)
        t_sent = clock.now()
        table.start_program()
        t_acked = clock.now()
        rel = table.relative_demand(traj)
        demand_check = DemandCheck(rel, d.units.fs_hz, t_sent, t_acked, start_actual)
        self._wait(traj, label, ui, demand_check if check else None)
        d0 = None
        if d.has("position_demand"):  # the drive holds the last setpoint now
            end = float(d.read("position_demand"))
            d0 = demand_check.finish(end) if check else end - float(rel[-1])
            # checked once a reading fell on motion: not by a standstill (the holding current)
            self.demand_checked = self.demand_checked or (check and demand_check.checks > 0)
        due = t_acked + n / d.units.fs_hz  # a recording past the program's end: its samples
        self._hold(due - clock.now(), label)  # ... while the drive holds, watched as at the start
        cb = ui.progress(f"upload {label}", n * table.sample_bytes(channels), "B")
        try:
            data = table.upload_recording(channels, cb, due)
        finally:
            ui.end_progress()
        layout = table.layout(channels)
        if peak is not None and "position_error" in layout.clipped(data):
            return None
        rec = decode_recording(layout, d.units.fs_hz, data)
        if d0 is None:
            return complete(rec, move, None, cut.start)
        demand = d0 + np.concatenate([rel, np.full(cut.tail, rel[-1])])
        return complete(rec, move, demand, cut.start)

    def _hold(self, hold_s: float, label: str) -> None:
        """A standstill [s] before the start or after the end: the drive holds its demand; the
        statusword is read every ``progress_s`` meanwhile (a fault shows, a communication
        watchdog is fed)."""
        clock, d = self.clock, self.d
        end = clock.now() + hold_s
        while clock.now() + self.polling.progress_s < end:
            clock.sleep_until(clock.now() + self.polling.progress_s)
            st = d.state()
            if st is not Cia402State.OPERATION_ENABLED:
                raise DriveError(f"drive left Operation Enabled ({st.value}) before the {label}")
        clock.sleep_until(end)  # the start then follows as it would follow the enable

    def _download(self, traj: Trajectory, label: str, ui: Reporter) -> None:
        n = traj.position_rad.size
        if self.table.holds(self.table.table_bytes(traj)):
            ui.step(f"{label}: the drive holds its {n} setpoints already")
            return
        ui.step(f"{label}: downloading {n} setpoints")
        cb = ui.progress(f"download {label}", n * 4, "B")
        try:
            self.table.load_program(traj, cb)
        finally:
            ui.end_progress()

    def _wait(self, traj: Trajectory, label: str, ui: Reporter, check: DemandCheck | None) -> None:
        """Poll until the program is done; a fault, a state change or a timeout stops it."""
        clock, n = self.clock, traj.position_rad.size
        p = self.polling
        limit_s = traj.duration_s * p.timeout_factor + p.timeout_margin_s
        start = clock.now()
        deadline, end = start + limit_s, start + traj.duration_s
        bar = ui.progress(f"run {label}", n, "cycles")

        def cb(_: float, total: float) -> None:  # one entry per cycle (the demand check)
            bar(min((clock.now() - start) * traj.fs_hz, total), total)

        try:
            while not self._poll(label, cb, n, check):
                now = clock.now()
                if now > deadline:
                    raise DriveError(
                        f"the {label} did not finish within {limit_s:.1f} s "
                        f"(program {traj.duration_s:.2f} s)"
                    )
                wake = now + p.poll_s if now + p.poll_s >= end else min(now + p.progress_s, end)
                clock.sleep_until(wake)
            bar(n, n)
        finally:
            ui.end_progress()

    def _watch(self, label: str) -> None:
        """The move's live following-error limit, read every poll (0x60F4 where mapped)."""
        guard, d = self._guard, self.d
        if guard.following_error_rad is None or not d.has("following_error_actual"):
            return
        rad = float(d.read("following_error_actual")) / d.units.counts_per_rad
        crossed = guard.following_error_crossed(rad, label)
        if crossed is not None:
            raise SafetyLimitError(crossed)

    def _poll(
        self, label: str, cb: Callable[[float, float], None], n: int, check: DemandCheck | None
    ) -> bool:
        """One poll: True once the program is done; DriveError if it cannot finish."""
        d = self.d
        status = self.table.program_status()
        st = d.state()
        if status == ProgramStatus.DONE:
            return True
        if status == ProgramStatus.ABORTED or st.faulted:
            raise DriveError(
                f"drive faulted during the {label} (state {st.value}, error code "
                f"{fault_text(d.error_code())})"
            )
        if status != ProgramStatus.RUNNING:
            raise DriveError(
                f"program status {status} during the {label}: the drive did not start it"
            )
        if st is not Cia402State.OPERATION_ENABLED:
            raise DriveError(f"drive left Operation Enabled ({st.value}) during the {label}")
        self._watch(label)
        cb(0.0, n)
        if check is not None and check.checks < CHECK_POLLS and d.has("program_position"):
            before = (self.clock.now(), int(d.read("program_position")))
            if check.moving(before[1]):
                demand = float(d.read("position_demand"))
                pos_b = int(d.read("program_position"))
                check.at_poll(before, demand, (self.clock.now(), pos_b))
        return False
