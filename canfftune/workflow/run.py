"""The commissioning workflow of one axis, step by step (:class:`Step`)::

    connect -> check -> backup -> excite -> capture -> identify -> validate (no FF) -> write
    + verify -> validate (with FF) -> store, or roll back

:class:`Run` talks to the drive through :class:`~canfftune.drive.drive.Drive`, moves it
through a :class:`~canfftune.motion.path.MotionPath` (which also says where the gains live)
and tells the user through a :class:`~canfftune.motion.path.Reporter`, so the command line
decides how it looks. Whatever goes wrong (an error or Ctrl-C), the drive is stopped and
disabled, the backed-up gains are written back (:mod:`.rollback`), and the trace and backup stay
on disk.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from ..bus.clock import MONOTONIC, Clock
from ..config.objects import RecorderChannel
from ..drive.cia402 import disabled_text
from ..drive.drive import Drive
from ..drive.objects import same_value
from ..drive.recording import Recording
from ..drive.settings import Setting, read_settings
from ..drive.store import StoreRequest, check_store
from ..errors import (
    BackupError,
    CanfftuneError,
    Declined,
    DriveError,
    TuneFailed,
    ValidationError,
)
from ..motion.path import MotionPath, Move, Reporter
from ..motion.select import make_path
from ..motion.table import Polling
from ..planning.trajectory import Trajectory
from ..traces.files import write_new_json
from ..traces.trace import write_trace
from . import interrupts
from .analysis import Outcome, fit_settings, identify_trace
from .backup import backup_document
from .checks import check_gains, check_validation_current, describe_program, plan_programs
from .guest import GuestSession
from .rollback import UNTOUCHED, Left, Rollback
from .storing import save, store_request
from .tracking import Tracking, tracking_of

IDENT_CHANNELS: tuple[RecorderChannel, ...] = (
    "position_demand",
    "position_actual",
    "velocity_actual",
    "current_command",
    "current_actual",
)
VALIDATION_CHANNELS: tuple[RecorderChannel, ...] = ("position_demand", "position_actual")
#: of the identification's channels, what the fit uses (a motion path may leave out the others)
FIT_CHANNELS: tuple[RecorderChannel, ...] = IDENT_CHANNELS[2:]


class Step(enum.StrEnum):
    """The steps of a run, as the one error line names them."""

    CONNECT = "connect"
    CHECK = "check"
    BACKUP = "backup"
    EXCITE = "excite"
    CAPTURE = "capture"
    IDENTIFY = "identify"
    VALIDATE = "validate"
    WRITE = "write"
    STORE = "store"


@dataclass(frozen=True)
class TuneOptions:
    """How to run: the run folder, store after a good validation, stop before the first motion,
    how the table path polls its program, the settling standstill before each validation move
    [s] (the position loop settles with the gains in force; not counted in the tracking error),
    the test program's repeats in one recording, the bus (kept in the backup as a hint), the
    clock every wait uses, the guest session on the bus (:mod:`.guest`: heartbeat supervision,
    EMCY policy, other masters; None: none) and the 0x1010 subindex ``store`` saves (None: the
    profile's ``[canopen] store``) and the bus' bit rate [bit/s]."""

    out_dir: Path
    store: bool = False
    dry_run: bool = False
    polling: Polling = field(default_factory=Polling)
    settle_s: float = 0.5
    repeat: int = 1
    bus: Mapping[str, Any] | None = None
    clock: Clock = MONOTONIC
    #: the bus' bit rate [bit/s] for the CSP bus budget (None: unknown)
    bitrate_bit_s: int | None = None
    guest: GuestSession | None = None
    store_subindex: int | None = None


@dataclass(frozen=True)
class TuneResult:
    """A finished run: the identification (None after a dry run), the gains written (drive
    units), the tracking, the files, whether stored, the final state, identity, backup and the
    notes of the guest session (EMCY warnings, the bus)."""

    outcome: Outcome | None
    written: Mapping[str, float | int]
    tracking: Tracking | None
    files: Mapping[str, str]
    stored: bool
    final_state: str
    identity: tuple[int, int, int]
    backup: Mapping[str, float | int] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    #: what the motion path saw on the bus in each run (CSP: jitter, late setpoints, ...)
    stream: Sequence[Mapping[str, Any]] = ()
    #: the CSP stream's bus budget (None for the table path)
    budget: Mapping[str, Any] | None = None


class Run:
    """One tune run on one drive; :meth:`execute` does the whole job. ``confirm`` asks before
    the first motion (None: do not ask); ``path`` defaults to the profile's."""

    def __init__(
        self,
        drive: Drive,
        opts: TuneOptions,
        ui: Reporter,
        confirm: Callable[[str], bool] | None = None,
        path: MotionPath | None = None,
    ) -> None:
        self.d, self.opts, self.ui, self.confirm = drive, opts, ui, confirm
        self.path = path or make_path(drive, opts.polling, opts.clock)
        self.profile = drive.profile
        self.files: dict[str, str] = {}
        self.backup: dict[str, float | int] | None = None
        self.settings: tuple[Setting, ...] = ()
        self.touched = False
        self.step_name = Step.CONNECT
        self.guard = opts.guest.guard(drive) if opts.guest is not None else None

    def _step(self, step: Step, text: str) -> None:
        self.step_name = step
        self.ui.step(text)

    def execute(self) -> TuneResult:
        """The whole run; TuneFailed (after the rollback) if it stopped part-way."""
        try:
            return self._execute()
        except BaseException as err:
            left = self._make_safe()
            cause: BaseException = err
            if (
                self.d.boot_ups
                and isinstance(err, CanfftuneError)
                and "boot-up message" not in str(err)
            ):
                # the node reset: that explains what the tool saw first (an aborted program...)
                cause = DriveError(
                    f"node {self.profile.drive.node_id} reset itself (boot-up "
                    f"message) during the run ({err})"
                )
            raise TuneFailed(
                self.step_name, cause, left.text, left.drive_state, left.gains_restored
            ) from err

    def _make_safe(self) -> Left:
        """The rollback with every signal deferred (a second Ctrl-C must not cut it short); a
        first press that lands before the deferral took hold starts it again (it is safe twice,
        and later presses never raise)."""
        for _ in range(3):
            try:
                with interrupts.deferred(then_raise=False):
                    return self._rollback()
            except KeyboardInterrupt:
                continue
        with interrupts.deferred(then_raise=False):
            return self._rollback()

    def _rollback(self) -> Left:
        self.d.accept_reset()
        if self.guard is not None:
            self.guard.disarm()
        if not self.touched:
            return UNTOUCHED
        backup_file = self.files.get("backup", "BACKUP.json")
        left = Rollback(
            self.d,
            self.path.stop,
            self.path.gains,
            self.backup,
            backup_file,
            lambda: self.path.restore(self.settings),
        ).run()
        if self.guard is not None:  # after the drive is safe: its supervision settings back
            failed = self.guard.finish()
            if failed:
                text = f"{left.text}; {', '.join(failed)} NOT written back: run canfftune restore"
                return dataclasses.replace(left, text=f"{text} {backup_file}")
        return left

    def _execute(self) -> TuneResult:
        identity = self._connect()
        ident_prog, val_prog = self._check()
        backup = self._backup(identity)
        if self.opts.dry_run:
            state = self.d.state().value
            return TuneResult(
                None, {}, None, dict(self.files), False, state, identity, backup, self._notes()
            )
        rec = self._excite(ident_prog)
        self._capture(rec)
        out, target = self._identify(rec, val_prog)
        before = self._validate(val_prog, with_ff=False)
        self._write(target)
        after = self._validate(val_prog, with_ff=True)
        self.ui.step("disabling the drive")
        final = disabled_text(self.d.disable())
        self._release()
        self._save_trace("validation_after", after, "validation with feedforward")
        tracking = self._compare(before, after)
        self._restore_settings()
        stored = self._store()
        return TuneResult(
            out,
            target,
            tracking,
            dict(self.files),
            stored,
            final,
            identity,
            backup,
            self._notes(),
            tuple(self.path.stats()),
            getattr(self.path, "budget", None),
        )

    def _restore_settings(self) -> None:
        """The settings the run changed go back (the gains stay: they are the result)."""
        if not self.settings:
            return
        self.ui.step(f"restoring the {len(self.settings)} drive settings the run changed")
        failed = self.path.restore(self.settings)
        if failed:
            raise DriveError(f"settings not restored: {'; '.join(failed)}")

    # --- the steps ----------------------------------------------------------------------------
    def _connect(self) -> tuple[int, int, int]:
        prof = self.profile
        self._step(Step.CONNECT, f"connecting to node {prof.drive.node_id} ({prof.drive.name})")
        return self.d.check_identity()

    def _check(self) -> tuple[Trajectory, Trajectory]:
        self._step(
            Step.CHECK,
            "checking the test program and the validation move against the "
            "limits, and that the axis stands still without a fault",
        )
        ident, val = plan_programs(self.profile, self.opts.settle_s, self.opts.repeat)
        for line in describe_program(self.profile, self.opts.repeat, ident.duration_s):
            self.ui.step(line)
        self.d.check_ready()
        self.path.preflight(self.opts.bitrate_bit_s, self.ui)
        req = self._store_request()
        if req is not None:
            check_store(self.d, req)
        travel = max(
            float(np.max(np.abs(ident.position_rad))), float(np.max(np.abs(val.position_rad)))
        )
        if self.confirm is not None and not self.confirm(
            f"The axis will move up to {travel:.1f} rad ({travel / (2 * math.pi):.1f} rev) "
            f"from where it stands, both ways. Continue?"
        ):
            raise Declined("declined: nothing moved")
        return ident, val

    def _backup(self, identity: tuple[int, int, int]) -> dict[str, float | int]:
        self._step(Step.BACKUP, "backing up the gains and the settings the run changes")
        self.backup = self.path.gains.read()
        self.settings = read_settings(self.d, self.path.settings())
        run_settings = self.guard.backup() if self.guard is not None else None
        doc = backup_document(
            self.profile, identity, self.backup, self.opts.bus, self.settings, run_settings
        )
        path = self.opts.out_dir / "backup.json"
        try:
            self.files["backup"] = str(write_new_json(path, doc))
        except FileExistsError as err:
            raise BackupError(
                f"{path} exists: a run never replaces a backup; give another --out"
            ) from err
        except OSError as err:
            raise BackupError(f"cannot write the backup {path} ({err})") from err
        self.ui.step(f"backup written to {self.files['backup']}")
        return dict(self.backup)

    def _excite(self, program: Trajectory) -> Recording:
        self._step(Step.EXCITE, "zeroing the feedforward gains")
        self.touched = True
        if self.guard is not None:
            self.ui.step("setting the heartbeat supervision for the run (0x1016, 0x1017, 0x6007)")
            self.guard.start()
        self.path.gains.write({n: 0.0 for n in self.backup or {}})
        move = Move(program, IDENT_CHANNELS, "test program", needed=FIT_CHANNELS)
        rec = self.path.play(move, self.ui)
        self.d.disable()  # no torque while the tool computes
        return rec

    def _capture(self, rec: Recording) -> None:
        self._step(Step.CAPTURE, "saving the trace")
        self._save_trace("trace", rec, "identification")

    def _identify(
        self, rec: Recording, val_prog: Trajectory
    ) -> tuple[Outcome, dict[str, float | int]]:
        self._step(Step.IDENTIFY, "identifying the axis")
        prof, d = self.profile, self.d
        lead = d.has("ff_lead")
        out = identify_trace(
            d.to_trace(rec, {}),
            prof.scaling.kt_nm_per_a,
            fit_settings(prof),
            d.units,
            prof.limits,
            with_lead=lead,
        )
        if out.current_loop is not None:
            cl = out.current_loop
            self.ui.step(
                f"current loop ({cl.source}): tau {cl.tau_s * 1e3:.3f} ms, dead time "
                f"{cl.dead_cycles} cycles; feedforward lead {cl.lead_s * 1e3:.3f} ms"
                + ("" if lead else " (the drive has no lead parameter)")
            )
        if out.gains is None:  # identify_trace computes them whenever it has the units
            raise DriveError("no gains were computed")
        values = {n: float(v) for n, v in out.gains.values().items()}
        check_gains(values, prof)
        check_validation_current(val_prog, out.ident, prof)
        return out, {n: self.path.gains.stored_value(n, v) for n, v in values.items()}

    def _validate(self, val_prog: Trajectory, with_ff: bool) -> Recording:
        self._step(
            Step.VALIDATE,
            "validation move with the new feedforward"
            if with_ff
            else "validation move without feedforward",
        )
        label = "validation move (with FF)" if with_ff else "validation move (no FF)"
        move = Move(val_prog, VALIDATION_CHANNELS, label, fresh=True, hold_lead_in=True)
        rec = self.path.play(move, self.ui)
        if not with_ff:
            self.d.disable()  # the gains are written without torque
            self._save_trace("validation_before", rec, "validation without feedforward")
        return rec

    def _write(self, target: Mapping[str, float | int]) -> None:
        self._step(Step.WRITE, "writing the gains and reading them back")
        self.path.gains.write(target)
        back = self.path.gains.verify(target)
        for n, v in target.items():
            if not same_value(back[n], v):
                raise DriveError(
                    f"{n} reads back {back[n]!r} after writing {v!r}; the drive "
                    "did not take the gain"
                )

    def _compare(self, before: Recording, after: Recording) -> Tracking:
        pb, rb = tracking_of(before)
        pa, ra = tracking_of(after)
        if not pa < pb:
            raise ValidationError(
                f"the new gains did not reduce the tracking error (peak {pb:.1f} -> "
                f"{pa:.1f} counts); the old gains were restored"
            )
        return Tracking(pb, pa, rb, ra)

    def _release(self) -> None:
        """After the last motion: the run's supervision settings written back (DriveError if
        one cannot be: the rollback tries again and names the backup)."""
        if self.guard is None:
            return
        self.ui.step("writing back the drive's heartbeat settings")
        failed = self.guard.finish()
        if failed:
            raise DriveError(f"could not write back {', '.join(failed)}")

    def _notes(self) -> tuple[str, ...]:
        return tuple(self.guard.notes()) if self.guard is not None else ()

    def _store_request(self) -> StoreRequest | None:
        return store_request(self.d, self.opts.store, self.opts.store_subindex)

    def _store(self) -> bool:
        req = self._store_request()
        if req is None:
            return False
        self._step(Step.STORE, f"{req.what} in non-volatile memory (up to {req.timeout_s:g} s)")
        save(self.d, req, self.opts.clock, self.ui)
        return True

    def _save_trace(self, key: str, rec: Recording, note: str) -> None:
        tr = self.d.to_trace(
            rec,
            {
                "drive": self.profile.drive.name,
                "profile": self.profile.path,
                "run": note,
                "created": datetime.now(UTC).isoformat(),
            },
        )
        self.files[key] = str(write_trace(self.opts.out_dir / f"{key}.csv", tr))
