"""Before anything moves: the test program and the validation move planned from the profile
and checked against its limits, the recorder's size and (with a rough or the identified
inertia) the current limit; the computed gains against ``[limits.gains]``. Pure: no I/O."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from ..config.objects import GAIN_NAMES
from ..config.profile import Profile
from ..errors import ProfileError, SafetyLimitError
from ..identify.fit import Identification
from ..planning.design import MoveSpec
from ..planning.program import Segment, build_program, check_within
from ..planning.scurve import MoveLimits, plan_move
from ..planning.trajectory import Trajectory, concatenate, hold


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
