"""The commissioning workflow of one axis, step by step (:class:`Step`)::

    connect -> check -> backup -> probe (programs fitted to it) -> excite -> capture -> identify
    (+ checks, loop response) -> validate (no FF) -> write + verify -> validate (with FF) [->
    refine: write + validate]... -> keep the best (if it reaches its prediction) -> store/roll back

:class:`Run` talks to the drive through :class:`~canfftune.drive.drive.Drive`, moves it
through a :class:`~canfftune.motion.path.MotionPath` (which also says where the gains live)
and tells the user through a :class:`~canfftune.motion.path.Reporter`, so the command line
decides how it looks. Whatever goes wrong (an error or Ctrl-C), the drive is stopped and
disabled, the backed-up gains are written back (:mod:`.rollback`), and the trace and backup stay
on disk.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Mapping
from datetime import UTC, datetime

import numpy as np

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
)
from ..motion.path import Guard, MotionPath, Reporter, feedforward_basis
from ..motion.select import make_path
from ..planning.trajectory import Trajectory
from ..traces.files import write_new_json
from ..traces.trace import write_trace
from . import tuning
from .analysis import Outcome, capture_settings, gains_of, identify_trace, require_trusted
from .backup import backup_document
from .checks import check_gains, check_validation_current, describe_program, plan_programs
from .limits import Prepared, check_validation_error, guard_refs, mark_clipped, prepare_motion
from .moves import ident_metadata, identification_move, validation_move
from .refusal import refusal
from .rollback import UNTOUCHED, Left, Rollback, uninterrupted
from .settle import move_part, settle_time_s, settling, with_settle
from .storing import save, store_request
from .tracking import Tracking, tracking_of
from .tuning import Step, TuneOptions, TuneResult
from .validation import Proof, Prover, fit_loop

__all__ = ["Run", "Step", "TuneOptions", "TuneResult"]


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
        self.watch = Guard()  # the live limits, once the run's guards are set
        self.touched = False
        self.step_name = Step.CONNECT
        self.guard = opts.guest.guard(drive) if opts.guest is not None else None
        self.settling: str | None = None  # how the validation without feedforward settled
        self.ident_meta: dict[str, str] = {}  # the test program trace's (.moves)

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
            if self.d.boot_ups and isinstance(err, CanfftuneError) and "boot-up" not in str(err):
                # the node reset: that explains what the tool saw first (an aborted program...)
                cause = DriveError(
                    f"node {self.profile.drive.node_id} reset itself (boot-up "
                    f"message) during the run ({err})"
                )
            raise TuneFailed(
                self.step_name, cause, left.text, left.drive_state, left.gains_restored
            ) from err

    def _make_safe(self) -> Left:
        """The rollback with every signal deferred (:func:`.rollback.uninterrupted`)."""
        return uninterrupted(self._rollback)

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
        if self.opts.dry_run:  # the probe only (--probe), or nothing moves
            if self.opts.probe:
                self._probe()
            else:
                self.ui.step(tuning.DRY_CURRENT)
            state = self._rollback().drive_state if self.touched else self.d.state().value
            return TuneResult(
                None, {}, None, dict(self.files), False, state, identity, backup, self._notes()
            )
        prep = self._probe()
        ident_prog, val_prog = prep.ident_prog, prep.val_prog
        self.watch = Guard(prep.limits.current_a, prep.limits.following_error_rad)
        rec = self._excite(ident_prog, prep)
        self._capture(rec)
        out, target, prover = self._identify(rec, ident_prog, val_prog)
        expected_rad = check_validation_error(prover, prep, self.profile)
        loop = prover.loop.response if prover is not None else prep.probe.loop
        settled_prog = with_settle(val_prog, settle_time_s(loop))  # until it settles
        before = self._validate(settled_prog, False, full=prover is None, error_rad=expected_rad)
        if prover is None:  # the loop's response from this clean run without feedforward
            out, prover = self._prover(before, settled_prog, val_prog, out)
        before_move = tracking_of(move_part(before, len(val_prog)))  # without the settle tail
        after, target, proof = self._prove(prover, val_prog, out, target, before_move[0])
        self.ui.step("disabling the drive")
        final = disabled_text(self.d.disable())
        self._release()
        self._save_trace("validation_after", after, "validation with feedforward")
        tracking = self._compare(before_move, after, proof)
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
            notes=self._notes(),
            stream=tuple(self.path.stats()),
            budget=getattr(self.path, "budget", None),
            proof=proof,
            settling=self.settling,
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
        self.settings = read_settings(self.d, [*self.path.settings(), *guard_refs(self.d)])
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

    def _probe(self) -> Prepared:
        """With the gains zeroed: the holding current, the drive's guards, the probe move (its
        trace saved) and the programs fitted to it (:func:`~.limits.prepare_motion`)."""
        self._step(Step.PROBE, "zeroing the feedforward gains")
        self.touched = True
        if self.guard is not None:
            self.ui.step("setting the heartbeat supervision for the run (0x1016, 0x1017, 0x6007)")
            self.guard.start()
        self.path.gains.write({n: 0.0 for n in self.backup or {}})
        plan, save = (self.opts.settle_s, self.opts.repeat), self._save_trace
        return prepare_motion(self.d, self.path, self.settings, self.ui, save, plan)

    def _excite(self, program: Trajectory, prep: Prepared) -> Recording:
        self._step(Step.EXCITE, "running the test program")
        self.ident_meta = ident_metadata(prep.probe.current_loop)
        move = identification_move(program, prep.probe.current_loop, self.watch)
        rec = self.path.play(move, self.ui)
        self.d.disable()  # no torque while the tool computes
        return mark_clipped(rec, prep.limits.current_a, self.d.units)

    def _capture(self, rec: Recording) -> None:
        self._step(Step.CAPTURE, "saving the trace")
        self._save_trace("trace", rec, "identification", self.ident_meta)

    def _identify(
        self, rec: Recording, ident_prog: Trajectory, val_prog: Trajectory
    ) -> tuple[Outcome, dict[str, float | int], Prover | None]:
        """Identify, check, compute the gains; the prover from the loop's response to this run,
        or None where the run had samples the path marked invalid (a glitch's answer outlasts
        any guard around it: the validation without feedforward, repeated until clean, gives
        the response instead)."""
        self._step(Step.IDENTIFY, "identifying the axis")
        prof, d = self.profile, self.d
        lead = d.has("ff_lead")
        settings, note = capture_settings(prof, rec.fs_hz)  # a path may capture slower
        if note is not None:
            self.ui.step(note)
        out = identify_trace(
            d.to_trace(rec, self.ident_meta),
            prof.scaling.kt_nm_per_a,
            settings,
            d.units,
            prof.limits,
            with_lead=lead,
        )
        cl = out.current_loop
        if out.gains is None or cl is None:  # identify_trace computes them
            raise DriveError("no gains were computed")
        self.ui.step(
            f"current loop ({cl.source}): tau {cl.tau_s * 1e3:.3f} ms, dead time "
            f"{cl.dead_cycles} cycles; feedforward lead {cl.lead_s * 1e3:.3f} ms"
            + ("" if lead else " (the drive has no lead parameter)")
        )
        require_trusted(out, self.ui)
        check_validation_current(val_prog, out.ident, prof)
        target = self._target(out.gains.values())
        if rec.valid is not None and not bool(np.all(np.asarray(rec.valid) > 0.5)):
            return out, target, None
        out, prover = self._prover(rec, ident_prog, val_prog, out)
        return out, target, prover

    def _prover(
        self,
        rec: Recording,
        ident_prog: Trajectory,
        val_prog: Trajectory,
        out: Outcome,
    ) -> tuple[Outcome, Prover]:
        """The loop's response from torque to tracking error, from the run ``rec`` of the
        program ``ident_prog`` (without feedforward, from enabling; its fit is a check too),
        and the prover of the validations of ``val_prog``."""
        cl = out.current_loop
        if cl is None:  # identify_trace computes it
            raise DriveError("no current loop was identified")
        trace = self.d.to_trace(rec, {})
        nominal = feedforward_basis(self.path, ident_prog, 0.0, cl)
        kt = self.profile.scaling.kt_nm_per_a
        loop = fit_loop(trace, nominal, out, kt, setpoint=rec.setpoint)
        out = dataclasses.replace(out, checks=(*out.checks, loop.check()))
        require_trusted(out)
        basis = feedforward_basis(self.path, val_prog, cl.lead_s if out.lead_applied else 0.0, cl)
        refit = functools.partial(fit_loop, trace, nominal, out, kt, setpoint=rec.setpoint)
        return out, Prover(basis, loop, out, self.d.units, self.opts.refine, refit)

    def _target(self, gains: Mapping[str, float]) -> dict[str, float | int]:
        """The gains as the drive will hold them, checked against the profile's limits."""
        values = {n: float(v) for n, v in gains.items()}
        check_gains(values, self.profile)
        return {n: self.path.gains.stored_value(n, v) for n, v in values.items()}

    def _prove(
        self,
        prover: Prover,
        val_prog: Trajectory,
        out: Outcome,
        target: dict[str, float | int],
        peak_before_counts: float,
    ) -> tuple[Recording, dict[str, float | int], Proof]:
        """Write, validate, refine while it pays (:class:`.validation.Prover`); the best
        trial's gains stay written; judged against the peak error without feedforward."""
        params = tuple(e.value for e in out.ident.estimates)
        recs: list[Recording] = []
        while True:
            self._write(target)
            recs.append(self._validate(val_prog, True, len(recs), False, prover.reach_rad(params)))
            t = prover.add(recs[-1], params, target)  # type: ignore[arg-type]
            self.ui.step(
                f"peak tracking error {t.peak_counts:.4g} counts (predicted "
                f"{t.predicted_peak_counts:.4g})"
            )
            nxt = prover.next_params()
            if nxt is None:
                break
            params = nxt
            target = self._target(
                gains_of(nxt, self.d.units, out.current_loop, out.lead_applied).values()
            )
            self.d.disable()  # the gains are written without torque
        k = prover.best()
        if len(recs) > 1:
            for i, r in enumerate(recs):
                self._save_trace(f"validation_trial_{i}", r, f"validation trial {i}")
        proof = prover.verdict(peak_before_counts)
        if k != len(recs) - 1 and proof.passed:  # a refused proof restores the old gains
            self.d.disable()
            target = prover.trials[k].gains
            self._write(target)
        return recs[k], dict(target), proof

    def _validate(
        self,
        val_prog: Trajectory,
        with_ff: bool,
        trial: int = 0,
        full: bool = False,
        error_rad: float | None = None,
    ) -> Recording:
        """One validation move; ``full``: recording what the loop's response is fitted from
        (the identification's channels); ``error_rad``: the peak error [rad] it is expected to
        reach (:class:`~canfftune.motion.path.Move`)."""
        ff = "refined feedforward" if trial else "new feedforward"
        self._step(
            Step.VALIDATE, f"validation move with{f' the {ff}' if with_ff else 'out feedforward'}"
        )
        kind = f"refined {trial}" if trial else "with FF" if with_ff else "no FF"
        label, per = f"validation move ({kind})", self.d.units.counts_per_rad
        move = validation_move(
            val_prog, label, self.watch, error_rad, per, with_ff=with_ff, full=full
        )
        rec = self.path.play(move, self.ui)
        if not with_ff:
            self.d.disable()  # the gains are written without torque
            self._save_trace("validation_before", rec, "validation without feedforward")
            self.settling = settling(rec).describe("the validation without feedforward")
            self.ui.step(self.settling)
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

    def _compare(self, before: tuple[float, float], after: Recording, proof: Proof) -> Tracking:
        """The tracking without (peak, RMS [counts]) and with feedforward; the refusal if the
        proof failed."""
        pb, rb = before
        pa, ra = tracking_of(after)
        if not proof.passed:
            raise refusal(proof)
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

    def _save_trace(
        self, key: str, rec: Recording, note: str, extra: Mapping[str, str] | None = None
    ) -> None:
        meta = {"drive": self.profile.drive.name, "profile": self.profile.path, "run": note}
        meta.update(extra or {})
        tr = self.d.to_trace(rec, {**meta, "created": datetime.now(UTC).isoformat()})
        self.files[key] = str(write_trace(self.opts.out_dir / f"{key}.csv", tr))
