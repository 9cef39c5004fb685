"""The limits of motion around a run's moves: the holding current first, then the drive's own
guards, then samples clipped at the current limit.

- :func:`hold_current` enables the axis at standstill (gains zeroed) for :data:`HOLD_S` and
  measures the current it needs to hold; :func:`check_hold` refuses a ``[limits] current_a``
  below that plus :data:`HOLD_MARGIN` before anything moves.
- :func:`set_guards` writes the drive's own limits for the run (:mod:`canfftune.drive.guards`;
  backed up with the run's settings, restored after it) and returns the limits the run's moves
  must fit: the profile's, tightened to what the drive had (its max current, its following
  error window) and to the position limits around the start; the following error to
  :data:`WINDOW_SHARE` of the window, so that the tool stops first.
- :func:`mark_clipped` marks the samples whose current reached the limit invalid: the drive
  clipped its command there, so the current no longer answers the motion.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from ..config.objects import ObjectRef, RecorderChannel
from ..config.profile import Limits, Profile
from ..drive.drive import Drive
from ..drive.guards import (
    GUARD_NAMES,
    GuardInputs,
    before_values,
    effective_limits,
    guard_values,
    position_window,
)
from ..drive.recording import Recording
from ..drive.settings import Setting
from ..drive.units import DriveUnits
from ..errors import SafetyLimitError, SdoAbort
from ..motion.path import MotionPath, Move, Reporter
from ..planning.trajectory import Trajectory
from .probe import (
    ProbeResult,
    analyse_probe,
    error_margin,
    fit_programs,
    held_error_rad,
    play_probe,
    predictor,
)
from .validation import Prover

#: how long the axis is held at standstill to measure its holding current [s]; the second half
#: is averaged (the first lets the position loop settle after the enable)
HOLD_S = 0.3
#: what the holding current records: the measured current, and the velocity a trace needs
#: besides (a position error would need a range to be recorded narrow, a velocity has one)
HOLD_CHANNELS: tuple[RecorderChannel, ...] = ("velocity_actual", "current_actual")
#: ``current_a`` must exceed the holding current by this share
HOLD_MARGIN = 0.2
#: a sample whose |current| reaches this share of the current limit was clipped by the drive
CLIPPED_SHARE = 0.98


def guard_refs(drive: Drive) -> list[tuple[str, ObjectRef]]:
    """The drive-side guards the profile maps, as ``(name, ref)`` for the run's settings."""
    return [(n, drive.ref(n)) for n in GUARD_NAMES if drive.has(n)]


def hold_current(drive: Drive, path: MotionPath, ui: Reporter) -> tuple[float, Recording]:
    """The |current| [A] the axis needs at standstill in its position loop (module docstring),
    and the recording; the drive is disabled afterwards."""
    fs = drive.profile.scaling.fs_hz
    n = max(int(round(HOLD_S * fs)), 4)
    zeros = np.zeros(n)
    ui.step(f"holding the axis at standstill for {HOLD_S:g} s to measure its holding current")
    traj = Trajectory(fs, zeros, zeros, zeros)
    rec = path.play(Move(traj, HOLD_CHANNELS, "holding current", fresh=True), ui)
    drive.disable()
    trace = drive.to_trace(rec, {})
    current = trace.get("current_a")
    if current is None:
        current = trace.get("current_cmd_a")
    if current is None or current.size < 2:
        return 0.0, rec
    return abs(float(np.mean(current[current.size // 2 :]))), rec


def check_hold(limits: Limits, hold_a: float, profile_path: str) -> None:
    """SafetyLimitError if ``limits.current_a`` [A] is below the holding current ``hold_a`` [A]
    plus :data:`HOLD_MARGIN`."""
    need = hold_a * (1.0 + HOLD_MARGIN)
    if limits.current_a < need:
        raise SafetyLimitError(
            f"the axis needs {hold_a:.2f} A to hold at standstill; [limits] current_a "
            f"{limits.current_a:g} A is below that plus {HOLD_MARGIN:.0%} ({need:.2f} A): "
            f"raise it in {profile_path} if the drive and motor allow, or balance the axis"
        )


def _rated_current_ma(drive: Drive) -> float | None:
    if not drive.has("motor_rated_current"):
        return None
    try:
        value = float(drive.read("motor_rated_current"))
    except SdoAbort:
        return None
    return value if value > 0 else None


#: the share of the run's following-error window (the profile's, or the drive's own where that
#: is smaller) its moves are planned and watched within: the tool's own guard stops a move that
#: a host hiccup pushes beyond its prediction before the drive's window faults the drive
WINDOW_SHARE = 0.9


def set_guards(
    drive: Drive, before: Mapping[str, float | int], rated: float | None, ui: Reporter
) -> Limits:
    """Write the drive's guards for the run (module docstring; ``before``: their values before
    it, :func:`~canfftune.drive.guards.before_values`; ``rated``: 0x6075 [mA] if known); the
    limits its moves must fit."""
    prof, units = drive.profile, drive.units
    start = int(drive.read("position_actual")) if drive.has("position_actual") else 0
    csp = prof.drive.motion == "csp"
    g = GuardInputs(prof.limits, units.counts_per_rad, start, rated, before, streamed=csp)
    lo, hi = position_window(g)
    room = min(start - lo, hi - start) / units.counts_per_rad
    if room <= 0:
        raise SafetyLimitError(
            f"the axis stands at {start} (position units), outside the drive's software "
            f"position limits {before.get('position_limit_min')}..."
            f"{before.get('position_limit_max')} (0x607D): move it inside before tuning"
        )
    done, refused = [], []
    for name, value in guard_values(g).items():
        try:
            drive.write(name, value)
            done.append(f"{name} {value} (was {before[name]})")
            if name == "max_current" and rated:  # the drive clamps its current there now
                drive.current_clamp_a = value * rated * 1e-6
        except SdoAbort as err:  # read-only, or a value the drive does not take: as it was
            refused.append(f"{name} (abort 0x{err.code:08X})")
    if done:
        ui.step("drive limits for the run: " + ", ".join(done))
    if refused:
        ui.step("drive limits left as they were (the drive refused them): " + ", ".join(refused))
    eff = effective_limits(prof.limits, before, units.counts_per_rad, rated)
    window = eff.following_error_rad
    return dataclasses.replace(
        eff,
        travel_rad=min(eff.travel_rad, room),
        following_error_rad=None if window is None else WINDOW_SHARE * window,
    )


def mark_clipped(rec: Recording, current_limit_a: float, units: DriveUnits) -> Recording:
    """``rec`` with the samples whose measured or commanded |current| reached
    :data:`CLIPPED_SHARE` of ``current_limit_a`` [A] marked invalid."""
    top = CLIPPED_SHARE * current_limit_a * units.current_counts_per_a
    cols = [rec.channels[n] for n in ("current_actual", "current_command") if n in rec.channels]
    if not cols:
        return rec
    hit = np.any([np.abs(c) >= top for c in cols], axis=0)
    if not hit.any():
        return rec
    valid = np.ones(hit.size) if rec.valid is None else np.asarray(rec.valid, dtype=np.float64)
    return dataclasses.replace(rec, valid=np.where(hit, 0.0, valid))


@dataclass(frozen=True)
class Prepared:
    """What the run moves within and what it plays: the limits (:func:`set_guards`), the
    holding current [A], the probe, the test program and validation move fitted to it, and the
    validation's peak following error [rad] as the probe predicts it (with the margin,
    :func:`~.probe.predictor`: what a packed recorder sizes its error by)."""

    limits: Limits
    hold_a: float
    probe: ProbeResult
    ident_prog: Trajectory
    val_prog: Trajectory
    val_error_rad: float | None = None


def prepare_motion(
    drive: Drive,
    path: MotionPath,
    settings: tuple[Setting, ...],
    ui: Reporter,
    save: Callable[[str, Recording, str], None],
    plan: tuple[float, int],
) -> Prepared:
    """Hold, guard, probe and fit (module docstring; the gains are zeroed already): the probe's
    recording goes to ``save(name, recording, what)``; ``plan`` = (settle [s], repeat) of
    :func:`~.checks.plan_programs`."""
    prof = drive.profile
    before, rated = before_values(settings), _rated_current_ma(drive)
    if rated and "max_current" in before:  # what the drive may draw until its guard is set
        drive.current_clamp_a = float(before["max_current"]) * rated * 1e-6
    hold, hold_rec = hold_current(drive, path, ui)
    save("hold", hold_rec, "holding current")
    check_hold(prof.limits, hold, prof.path)
    ui.step(f"holding current {hold:.2f} A (limit {prof.limits.current_a:g} A)")
    lim = set_guards(drive, before, rated, ui)
    traj, rec = play_probe(drive, path, ui, lim)
    rec = mark_clipped(rec, lim.current_a, drive.units)
    save("probe", rec, "probe move")
    res = analyse_probe(drive, traj, rec, lim)
    ui.step(res.describe())
    fitted = dataclasses.replace(prof, limits=lim)
    ident, val = fit_programs(fitted, res, plan[0], plan[1], ui)
    return Prepared(lim, hold, res, ident, val, predictor(res, fitted)(val).error_rad)


def check_validation_error(prover: Prover | None, prep: Prepared, profile: Profile) -> float | None:
    """Before the validation without feedforward: its peak following error as the loop model
    of the test program predicts it (richer than the probe's), on the CSP path at least what a
    held target leaves (:func:`~.probe.held_error_rad`), plus the margin; SafetyLimitError,
    with the numbers, above the run's window (no check without a loop model). Returns the peak
    [rad] the move is expected to reach: the larger of that and the probe's prediction (None
    without a loop model: the move's error is then what the loop model is fitted from, in
    full)."""
    val_prog, lim = prep.val_prog, prep.limits
    if prover is None:
        return None
    peak = prover.predicted_peak_counts((0.0, 0.0, 0.0, 0.0)) / prover.units.counts_per_rad
    speed = float(np.max(np.abs(val_prog.velocity_rad_s), initial=0.0))
    peak = max(peak, held_error_rad(profile, prover.ident, lim.current_a, speed))
    margin = error_margin(profile)
    expected = max(peak * (1.0 + margin), prep.val_error_rad or 0.0)
    if lim.following_error_rad is None or peak * (1.0 + margin) <= lim.following_error_rad:
        return expected
    raise SafetyLimitError(
        f"the validation move would reach a following error of {peak:.3g} rad without "
        f"feedforward (+{margin:.0%}: {peak * (1.0 + margin):.3g} rad), predicted from the "
        f"test program; the run's window is {lim.following_error_rad:.3g} rad: lower "
        f"[program.validation] in {profile.path}, or widen the window if the machine allows"
    )
