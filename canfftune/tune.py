"""The commissioning workflow: check -> back up -> excite -> capture -> identify -> gains ->
write + verify -> validate -> store, or roll back.

Talks to the drive only through :class:`~canfftune.drive.Drive` and to the user only through a
:class:`Reporter`, so the CLI decides how it looks. Whatever goes wrong (an error or Ctrl-C), the
drive is stopped and disabled, the backed-up gains are written back, and the trace and backup
stay on disk.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from . import interrupts
from .drive import Drive, Recording, same_value
from .errors import (
    CanfftuneError,
    DriveError,
    DriveTimeout,
    Interrupted,
    ProfileError,
    SafetyLimitError,
    interrupt_text,
    signum_of,
)
from .identify.fit import Identification
from .identify.scurve import (
    MoveLimits,
    Segment,
    Trajectory,
    build_program,
    check_within,
    concatenate,
    hold,
    plan_move,
)
from .motion import MotionPath, Reporter, make_path
from .profile import GAIN_NAMES, MoveSpec, Profile
from .results import Outcome, fit_settings, identify_trace
from .trace import atomic_write, write_new, write_trace

IDENT_CHANNELS = (
    "position_demand",
    "position_actual",
    "velocity_actual",
    "current_command",
    "current_actual",
)
VALIDATION_CHANNELS = ("position_demand", "position_actual")


@dataclass(frozen=True)
class TuneOptions:
    out_dir: Path
    store: bool = False
    dry_run: bool = False
    poll_s: float = 0.02
    #: standstill at the start of each validation run, so the position loop (integrator) has
    #: settled with the gains in force before the move; not counted in the tracking error
    settle_s: float = 0.5
    #: the test program is run this many times in one recording (averages noise)
    repeat: int = 1
    #: a run may take this much longer than its program before it counts as stuck
    timeout_factor: float = 3.0
    timeout_margin_s: float = 5.0
    #: where the drive is (interface, channel, bitrate), kept in the backup as a hint
    bus: Mapping[str, Any] | None = None


@dataclass(frozen=True)
class Tracking:
    """Tracking error of the validation move, position counts."""

    peak_before_counts: float
    peak_after_counts: float
    rms_before_counts: float
    rms_after_counts: float

    @property
    def ratio(self) -> float:
        return (
            self.peak_before_counts / self.peak_after_counts
            if self.peak_after_counts > 0
            else math.inf
        )

    def as_dict(self) -> dict[str, float]:
        return {
            "peak_before_counts": self.peak_before_counts,
            "peak_after_counts": self.peak_after_counts,
            "ratio": self.ratio,
            "rms_before_counts": self.rms_before_counts,
            "rms_after_counts": self.rms_after_counts,
        }


@dataclass(frozen=True)
class TuneResult:
    outcome: Outcome | None
    written: Mapping[str, float | int]
    tracking: Tracking | None
    files: Mapping[str, str]
    stored: bool
    final_state: str
    identity: tuple[int, int, int]
    backup: Mapping[str, float | int] = field(default_factory=dict)


@dataclass(frozen=True)
class Left:
    """What the rollback left: the one-line text, the drive's state as read back after it
    ("untouched" if nothing was written or moved, "unknown" if it could not be read), and
    whether the backed-up gains are back in the drive (None: none were changed)."""

    text: str
    drive_state: str
    gains_restored: bool | None


UNTOUCHED = Left("untouched (nothing was written or moved)", "untouched", None)


class TuneFailed(CanfftuneError):
    """A run that stopped part-way: says the step, and what the drive was left in."""

    def __init__(self, step: str, cause: BaseException, left: Left | str) -> None:
        if isinstance(left, str):
            left = Left(left, left, None)
        self.step, self.cause, self.left = step, cause, left.text
        self.drive_state, self.gains_restored = left.drive_state, left.gains_restored
        if isinstance(cause, CanfftuneError):
            self.exit_code = cause.exit_code
        elif isinstance(cause, KeyboardInterrupt):
            self.exit_code = 128 + signum_of(cause)
        else:
            self.exit_code = 1
        if isinstance(cause, KeyboardInterrupt):
            what = interrupt_text(signum_of(cause))
        elif isinstance(cause, Interrupted):
            what = interrupt_text(cause.signum) if str(cause) == "interrupted" else str(cause)
        else:
            what = str(cause)
        self.what = what
        super().__init__(f"{step} failed: {what}; drive left {left.text}")

    def as_json(self) -> dict[str, Any]:
        """The ``error`` object of ``--json``: step, cause, drive state, gains restored."""
        return {
            "step": self.step,
            "cause": self.what,
            "drive_state": self.drive_state,
            "gains_restored": self.gains_restored,
            "exit_code": self.exit_code,
        }


def _segment(m: MoveSpec) -> Segment:
    return Segment(
        m.distance_rad, MoveLimits(m.velocity_rad_s, m.acceleration_rad_s2, m.jerk_rad_s3)
    )


def _samples_needed(profile: Profile, settle_s: float) -> tuple[float, float]:
    """Lower bounds of the samples the test program and the validation move take, from the
    planned durations (no arrays): refuses a profile whose program cannot fit before any big
    allocation."""
    pr, fs = profile.program, profile.scaling.fs_hz

    def move_s(m: MoveSpec) -> float:
        return plan_move(
            m.distance_rad, MoveLimits(m.velocity_rad_s, m.acceleration_rad_s2, m.jerk_rad_s3)
        ).duration_s

    ident_s = 2 * pr.rest_s + sum(2 * move_s(m) + 2 * pr.dwell_s for m in pr.segments)
    val_s = settle_s + 2 * pr.rest_s + 2 * move_s(pr.validation) + 2 * pr.dwell_s
    return ident_s * fs, val_s * fs


def plan_programs(
    profile: Profile, settle_s: float = 0.0, repeat: int = 1
) -> tuple[Trajectory, Trajectory]:
    """The identification program (``repeat`` times in one recording) and the validation move
    (out and back, after ``settle_s`` [s] of standstill), checked against the profile's limits
    and the recorder's size before anything moves."""
    pr, lim, fs = profile.program, profile.limits, profile.scaling.fs_hz
    limits = MoveLimits(lim.velocity_rad_s, lim.acceleration_rad_s2, lim.jerk_rad_s3)
    try:
        ident_need, val_need = _samples_needed(profile, settle_s)
        for name, need in (("test program", ident_need * repeat), ("validation move", val_need)):
            if not math.isfinite(need) or need > profile.recorder.max_samples:
                raise SafetyLimitError(
                    f"{name} needs {need:.0f} samples, the recorder holds "
                    f"{profile.recorder.max_samples}; shorten it ([program] "
                    f"in {profile.path})"
                )
        ident = build_program([_segment(s) for s in pr.segments], fs, pr.dwell_s, pr.rest_s)
        if repeat > 1:
            ident = concatenate([ident] * repeat)
        val = concatenate(
            [
                hold(fs, settle_s),
                build_program([_segment(pr.validation)], fs, pr.dwell_s, pr.rest_s),
            ]
        )
    except (ValueError, ArithmeticError) as err:
        raise ProfileError(profile.path, "program", f"cannot be planned ({err})") from err
    for name, traj in (("test program", ident), ("validation move", val)):
        bad = check_within(traj, limits, lim.travel_rad)
        if bad:
            raise SafetyLimitError(
                f"{name} exceeds the profile's limits ({bad[0]}); change "
                f"[program] or [limits] in {profile.path}"
            )
        if traj.position_rad.size > profile.recorder.max_samples:
            raise SafetyLimitError(
                f"{name} needs {traj.position_rad.size} samples, the recorder "
                f"holds {profile.recorder.max_samples}; shorten it"
            )
        rough = _rough_mechanics(profile)
        if rough is not None:
            check_current(
                name,
                peak_current_a(traj, rough[0], 0.0, rough[1], 0.0, profile.scaling.kt_nm_per_a),
                profile,
                "the profile's rough inertia and torque",
            )
    return ident, val


def describe_program(profile: Profile, repeat: int, duration_s: float) -> list[str]:
    """Lines that say which test program runs (printed before anything moves)."""
    pr = profile.program
    head = (
        f"test program {'designed from the limits' if pr.designed else 'from [program]'}: "
        f"{len(pr.segments)} out-and-back segments"
        + (f", {repeat} times" if repeat > 1 else "")
        + f", {duration_s:.2f} s"
    )
    lines = [head]
    for i, m in enumerate(pr.segments, 1):
        lines.append(
            f"  segment {i}: {m.distance_rad / (2 * math.pi):.2f} rev at "
            f"{m.velocity_rad_s:.4g} rad/s, {m.acceleration_rad_s2:.4g} rad/s², "
            f"{m.jerk_rad_s3:.4g} rad/s³"
        )
    v = pr.validation
    lines.append(
        f"  validation: {v.distance_rad / (2 * math.pi):.2f} rev at "
        f"{v.velocity_rad_s:.4g} rad/s, {v.acceleration_rad_s2:.4g} rad/s²"
    )
    lines += [f"  note: {n}" for n in pr.notes]
    return lines


def _rough_mechanics(profile: Profile) -> tuple[float, float] | None:
    """``[limits] rough_inertia_kgm2`` [kg·m²] and ``rough_torque_nm`` (friction + gravity,
    [N·m]) if the profile gives a rough inertia."""
    j = profile.limits.rough_inertia_kgm2
    if j is None:
        return None
    return float(j), float(profile.limits.rough_torque_nm)


def peak_current_a(
    traj: Trajectory,
    j_kgm2: float,
    b_nms_per_rad: float,
    mf_nm: float,
    ma_nm: float,
    kt_nm_per_a: float,
) -> float:
    """Largest |current| [A] the trajectory needs on an axis with these mechanics (SI):
    ``|J*a + B*w + Mf*sign(w) + Ma| / Kt``; ``Mf`` counts at standstill too (breakaway)."""
    w, a = traj.velocity_rad_s, traj.acceleration_rad_s2
    torque = j_kgm2 * a + b_nms_per_rad * w + mf_nm * np.where(w >= 0, 1.0, -1.0) + ma_nm
    torque_back = j_kgm2 * a + b_nms_per_rad * w + mf_nm * np.where(w > 0, 1.0, -1.0) + ma_nm
    peak = max(float(np.max(np.abs(torque))), float(np.max(np.abs(torque_back))))
    return peak / abs(kt_nm_per_a)


def check_current(name: str, i_peak_a: float, profile: Profile, basis: str) -> None:
    """Refuse a move whose estimated peak current exceeds ``[limits] current_a``."""
    top = profile.limits.current_a
    if not i_peak_a <= top:
        raise SafetyLimitError(
            f"the {name} needs about {i_peak_a:.3g} A (estimated from "
            f"{basis}), the profile limits the current to {top:g} A; lower "
            f"the move's acceleration or speed in {profile.path}"
        )


def check_validation_current(val: Trajectory, ident: Identification, profile: Profile) -> None:
    """Before the validation moves: their peak current from the identified mechanics."""
    i_peak = peak_current_a(
        val,
        ident.j_kgm2.value,
        ident.b_nms_per_rad.value,
        abs(ident.mf_nm.value),
        ident.ma_nm.value,
        profile.scaling.kt_nm_per_a,
    )
    check_current("validation move", i_peak, profile, "the identified J, B, Mf, Ma")


def check_gains(values: Mapping[str, float], profile: Profile) -> None:
    """Refuse gains that are not finite or exceed ``[limits.gains]``."""
    lim = profile.limits.gains
    for name in GAIN_NAMES:
        v, top = values[name], getattr(lim, name)
        if not math.isfinite(v) or abs(v) > top:
            raise SafetyLimitError(
                f"computed {name} = {v:.6g} exceeds the profile's limit "
                f"{top:g} ([limits.gains] in {profile.path}); nothing was "
                "written; check the trace and the scaling"
            )


def write_json(path: Path, obj: Any) -> Path:
    text = json.dumps(obj, indent=2, sort_keys=True).encode()
    return atomic_write(path, lambda f: f.write(text))


BACKUP_VERSION = 2


def backup_document(
    profile: Profile,
    identity: tuple[int, int, int],
    values: Mapping[str, float | int],
    bus: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """A self-contained backup (format 2): node id, identity and each object's name, index,
    subindex, type and value, so that ``canfftune restore`` needs no profile. The profile's
    path (absolute) and ``bus`` (where the drive was) are kept as hints only."""
    doc: dict[str, Any] = {
        "canfftune_backup": BACKUP_VERSION,
        "created": datetime.now(UTC).isoformat(),
        "profile": str(Path(profile.path).resolve()),
        "drive": profile.drive.name,
        "node_id": profile.drive.node_id,
        "identity": {
            "vendor_id": identity[0],
            "product_code": identity[1],
            "revision": identity[2],
        },
        "objects": [
            {
                "name": n,
                "index": profile.objects[n].index,
                "subindex": profile.objects[n].subindex,
                "type": profile.objects[n].type,
                "value": v,
            }
            for n, v in values.items()
        ],
    }
    if bus:
        doc["bus"] = dict(bus)
    return doc


def tracking_of(rec: Recording) -> tuple[float, float]:
    """Peak and RMS of |position demand - position actual| [counts], from the first moving
    sample of the demand to the end (the settling standstill before it is not counted)."""
    demand = rec.channels["position_demand"]
    moving = np.flatnonzero(demand != demand[0])
    start = max(int(moving[0]) - 1, 0) if moving.size else 0
    e = demand[start:] - rec.channels["position_actual"][start:]
    return float(np.max(np.abs(e))), float(np.sqrt(np.mean(e**2)))


class Run:
    """One tune run on one drive; :meth:`execute` does the whole job."""

    def __init__(
        self,
        drive: Drive,
        opts: TuneOptions,
        ui: Reporter,
        confirm: Callable[[str], bool] | None = None,
        path: MotionPath | None = None,
    ) -> None:
        self.d, self.opts, self.ui, self.confirm = drive, opts, ui, confirm
        self.path = path or make_path(
            drive, opts.poll_s, opts.timeout_factor, opts.timeout_margin_s
        )
        self.profile = drive.profile
        self.files: dict[str, str] = {}
        self.backup: dict[str, float | int] | None = None
        self.touched = False
        self.step_name = "connect"

    def _step(self, name: str, text: str) -> None:
        self.step_name = name
        self.ui.step(text)

    def _play(
        self, traj: Trajectory, channels: Sequence[str], label: str, fresh: bool = False
    ) -> Recording:
        return self.path.play(traj, channels, label, self.ui, fresh=fresh)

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

    def execute(self) -> TuneResult:
        try:
            return self._execute()
        except BaseException as err:
            with interrupts.deferred(then_raise=False):  # a second Ctrl-C must not cut it short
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
            raise TuneFailed(self.step_name, cause, left) from err

    def _execute(self) -> TuneResult:
        d, prof = self.d, self.profile
        self._step("connect", f"connecting to node {prof.drive.node_id} ({prof.drive.name})")
        identity = d.check_identity()
        self._step(
            "check",
            "checking the test program and the validation move against the "
            "limits, and that the axis stands still without a fault",
        )
        ident_prog, val_prog = plan_programs(prof, self.opts.settle_s, self.opts.repeat)
        for line in describe_program(prof, self.opts.repeat, ident_prog.duration_s):
            self.ui.step(line)
        d.check_ready()
        travel = max(
            float(np.max(np.abs(ident_prog.position_rad))),
            float(np.max(np.abs(val_prog.position_rad))),
        )
        if self.confirm is not None and not self.confirm(
            f"The axis will move up to {travel:.1f} rad ({travel / (2 * math.pi):.1f} rev) "
            f"from where it stands, both ways. Continue?"
        ):
            raise Interrupted("not confirmed: nothing moved")
        self._step("backup", "backing up the gains")
        self.backup = d.read_gains()
        doc = backup_document(prof, identity, self.backup, self.opts.bus)
        text = json.dumps(doc, indent=2, sort_keys=True).encode()
        self.files["backup"] = str(write_new(self.opts.out_dir / "backup.json", text))
        self.ui.step(f"backup written to {self.files['backup']}")
        if self.opts.dry_run:
            return TuneResult(
                None, {}, None, dict(self.files), False, d.state(), identity, dict(self.backup)
            )

        self._step("excite", "zeroing the feedforward gains")
        self.touched = True
        d.write_gains({n: 0.0 for n in self.backup})
        rec = self._play(ident_prog, IDENT_CHANNELS, "test program")
        d.disable()  # no torque while the tool computes
        self._step("capture", "saving the trace")
        self._save_trace("trace", rec, "identification")

        self._step("identify", "identifying the axis")
        out = identify_trace(
            self.d.to_trace(rec, {}),
            prof.scaling.kt_nm_per_a,
            fit_settings(prof),
            prof.scaling,
            prof.limits,
            with_lead=d.has("ff_lead"),
        )
        if out.current_loop is not None:
            cl = out.current_loop
            self.ui.step(
                f"current loop ({cl.source}): tau {cl.tau_s * 1e3:.3f} ms, dead time "
                f"{cl.dead_cycles} cycles; feedforward lead {cl.lead_s * 1e3:.3f} ms"
                + ("" if d.has("ff_lead") else " (the drive has no lead parameter)")
            )
        assert out.gains is not None
        values = {n: float(v) for n, v in out.gains.values().items()}
        check_gains(values, prof)
        check_validation_current(val_prog, out.ident, prof)
        target = {n: d.stored_value(n, v) for n, v in values.items()}

        self._step("validate", "validation move without feedforward")
        before = self._play(val_prog, VALIDATION_CHANNELS, "validation move (no FF)", fresh=True)
        d.disable()  # the gains are written without torque
        self._save_trace("validation_before", before, "validation without feedforward")

        self._step("write", "writing the gains and reading them back")
        d.write_gains(target)
        back = d.verify_gains(target)
        for n, v in target.items():
            if not same_value(back[n], v):
                raise DriveError(
                    f"{n} reads back {back[n]!r} after writing {v!r}; the drive "
                    "did not take the gain"
                )

        self._step("validate", "validation move with the new feedforward")
        after = self._play(val_prog, VALIDATION_CHANNELS, "validation move (with FF)", fresh=True)
        self.ui.step("disabling the drive")
        final = d.disable()
        self._save_trace("validation_after", after, "validation with feedforward")
        pb, rb = tracking_of(before)
        pa, ra = tracking_of(after)
        tracking = Tracking(pb, pa, rb, ra)
        if not pa < pb:
            raise DriveError(
                f"the new gains did not reduce the tracking error (peak {pb:.1f} -> "
                f"{pa:.1f} counts); the old gains were restored"
            )
        stored = False
        if self.opts.store and d.has("store_parameters"):
            self._step("store", "storing the parameters in non-volatile memory")
            d.store()
            stored = True
        return TuneResult(
            out, target, tracking, dict(self.files), stored, final, identity, dict(self.backup)
        )

    def _make_safe(self) -> Left:
        """Stop, disable, restore the backed-up gains; says what the drive is left in. Each
        action is tried even if an earlier one failed (or the user presses Ctrl-C again); after
        :data:`~canfftune.interrupts.ABANDON_AFTER` presses it stops where it is and says so."""
        d = self.d
        d.accept_reset()  # a node that reset is made safe like any other
        if not self.touched:
            return UNTOUCHED
        backup_file = self.files.get("backup", "BACKUP.json")
        steps = ("stop", "disable", "restore the gains")

        def abandoned(at: str) -> Left | None:
            if not interrupts.abandoned():
                return None
            done = ", ".join(steps[: steps.index(at)]) or "nothing"
            return Left(
                f"in an unknown state (rollback stopped before '{at}' after "
                f"{interrupts.presses()} Ctrl-C; done: {done}); check the drive and run "
                f"canfftune restore {backup_file}",
                "unknown",
                False,
            )

        try:
            st: str | None = d.state()
        except BaseException:  # noqa: BLE001 - keep going: the next action may still work
            st = None
        if st in (None, "OPERATION ENABLED"):
            _attempt(d.quick_stop)
        _attempt(d.stop_program)
        stop = abandoned("disable")
        if stop is not None:
            return stop
        state, known = self._disable()
        if state.startswith("FAULT"):
            try:
                state = f"{state} ({d.fault_text()})"
            except BaseException:  # noqa: BLE001
                pass
        if self.backup is None:
            return Left(state, known, None)
        stop = abandoned("restore the gains")
        if stop is not None:
            return stop
        note, restored = self._restore_gains()
        return Left(f"{state}, {note}", known, restored)

    def _disable(self) -> tuple[str, str]:
        """Disable for the rollback: (the text, the state name or "unknown")."""
        d = self.d
        try:
            state = d.disable()
            return state, state.split(" (")[0]
        except BaseException as err:  # noqa: BLE001
            try:
                st = d.state()
                return f"{st} (could not disable: {_short(err)})", st
            except BaseException:  # noqa: BLE001
                return f"in an unknown state (could not disable: {_short(err)})", "unknown"

    def _restore_gains(self) -> tuple[str, bool]:
        """Write the backup back, each gain even if another fails, verify, one more round for
        what does not read back; says what happened, and whether they are back."""
        d, backup = self.d, self.backup or {}
        errors: dict[str, BaseException] = {}
        todo = dict(backup)
        back: dict[str, float | int] = {}
        for _ in range(2):
            for n, v in todo.items():
                try:
                    d.write(n, v)
                    errors.pop(n, None)
                except BaseException as err:  # noqa: BLE001
                    errors[n] = err
            try:
                back = d.verify_gains(backup)
            except BaseException as err:  # noqa: BLE001
                return (
                    f"old gains NOT verified ({_short(err)}); run canfftune restore "
                    f"{self.files.get('backup', 'BACKUP.json')}"
                ), False
            todo = {n: v for n, v in backup.items() if not same_value(back[n], v)}
            if not todo:
                return "old gains restored", True
        n = next(iter(todo))
        why = f": {_short(errors[n])}" if n in errors else ""
        return (
            f"old gains NOT restored ({n} reads {back[n]!r}, the backup holds "
            f"{backup[n]!r}{why}); run canfftune restore "
            f"{self.files.get('backup', 'BACKUP.json')}"
        ), False


def _short(err: BaseException) -> str:
    """An error of the rollback, short (the cause of the run's failure is said already)."""
    if isinstance(err, DriveTimeout):
        return "no answer from the drive"
    if isinstance(err, KeyboardInterrupt):
        return "interrupted"
    return str(err)


def _attempt(action: Callable[[], Any]) -> None:
    try:
        action()
    except BaseException:  # noqa: BLE001 - the rollback goes on
        pass
