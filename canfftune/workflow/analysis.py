"""From a trace to identified parameters and gains: the identification settings a profile (and
the command line) gives, the plausibility checks of a trace, the current loop, and the gains in
the drive's units (through :class:`~canfftune.drive.units.DriveUnits`)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..config.profile import Limits, Profile
from ..drive.units import DriveUnits, Gains
from ..errors import IdentificationError
from ..identify.current_loop import (
    CurrentLoop,
    from_profile,
    identify_current_loop,
    loop_from_metadata,
)
from ..identify.fit import (
    FitData,
    FitSettings,
    Identification,
    fit_axis,
)
from ..identify.gains import feedforward_gains
from ..identify.settings import CurrentChoice
from ..identify.signals import FloatArray, bridge_invalid
from ..identify.trust import (
    MAX_INVALID_SHARE,
    MIN_CAPTURE_PER_CUTOFF,
    Check,
    acceleration_check,
    capture_checks,
    current_step_check,
    excess_invalid_share,
    failures,
    j_phase_checks,
    provable,
    residual_check,
    slower_than_loop,
    trusted,
)
from ..motion.path import Reporter
from ..traces.trace import Trace, require_current

#: without a profile: no feed axis turns faster [rad/s] (about 190 000 rpm) ...
MAX_PLAUSIBLE_SPEED_RAD_S = 2.0e4
#: ... or draws more current [A]
MAX_PLAUSIBLE_CURRENT_A = 1.0e4
#: with a profile: how far above its velocity and current limits a trace may go
PLAUSIBLE_OVER_LIMIT = 5.0
#: sampling rates [Hz] a drive's recorder can have
PLAUSIBLE_FS_HZ = (10.0, 1.0e6)


@dataclass(frozen=True)
class Outcome:
    """Identification of one trace, with gains when the drive's scaling is known."""

    ident: Identification
    fit: FitData
    gains: Gains | None
    #: the current loop (identified from command and measurement, else the profile's)
    current_loop: CurrentLoop | None = None
    #: whether the gains include the feedforward lead (the drive has such a parameter)
    lead_applied: bool = False
    #: the checks on the identification itself (:mod:`canfftune.identify.trust`)
    checks: tuple[Check, ...] = ()
    #: where the velocity came from ("position": its central difference; "column"; "column,
    #: re-timed": a backward difference moved back by half a sample)
    velocity_source: str = "column"

    @property
    def trusted(self) -> bool:
        """Every check on the identification passed."""
        return trusted(self.checks)

    @property
    def on_proof(self) -> bool:
        """Not trusted, but only by checks a proof on the axis may stand in for
        (:func:`canfftune.identify.trust.provable`): J must come from the tracking error."""
        return not self.trusted and provable(self.checks)


def require_trusted(out: Outcome, ui: Reporter | None = None) -> None:
    """IdentificationError unless ``out`` is trusted or on proof (:attr:`Outcome.on_proof`,
    then said on ``ui``)."""
    if not (out.trusted or out.on_proof):
        raise IdentificationError(f"the identification is not trusted: {failures(out.checks)}")
    if out.on_proof and ui is not None:
        ui.step(
            f"the fit's J is not trusted ({failures(out.checks)}: a capture slower than the "
            "loop); J is to be proven by the tracking error with the gains"
        )


def fit_settings(
    profile: Profile | None, cutoff_hz: float | None = None, current: CurrentChoice | None = None
) -> FitSettings:
    """Identification settings from a profile (defaults without one), flags overriding."""
    base = FitSettings()
    if profile is not None:
        ids = profile.identify
        base = FitSettings(
            cutoff_hz=ids.cutoff_hz,
            filter_order=ids.filter_order,
            min_speed_rad_s=ids.min_speed_rad_s,
            guard_s=ids.guard_s,
            current=ids.current,
            current_loop_tau_s=profile.scaling.current_loop_tau_s,
        )
    return dataclasses.replace(
        base,
        cutoff_hz=base.cutoff_hz if cutoff_hz is None else cutoff_hz,
        current=base.current if current is None else current,
    )


def capture_settings(profile: Profile, capture_hz: float) -> tuple[FitSettings, str | None]:
    """The profile's identification settings for a capture at ``capture_hz`` [Hz]: the filter
    cutoff lowered to what that rate supports (``MIN_CAPTURE_PER_CUTOFF``), with the line that
    says so (None: the profile's cutoff holds)."""
    settings = fit_settings(profile)
    top = capture_hz / MIN_CAPTURE_PER_CUTOFF
    if settings.cutoff_hz <= top:
        return settings, None
    note = (
        f"filter cutoff {top:.4g} Hz instead of {settings.cutoff_hz:.4g} Hz: the capture runs "
        f"at {capture_hz:.4g} Hz"
    )
    return dataclasses.replace(settings, cutoff_hz=top), note


def _peak(x: Any) -> float:
    a = np.asarray(x, dtype=np.float64)
    return float(np.max(np.abs(a))) if a.size else 0.0


def check_plausible(trace: Trace, limits: Limits | None = None) -> None:
    """Refuse a trace whose velocity [rad/s] or current [A] no axis can have (another unit,
    e.g. counts/s or current counts, in an SI column); with ``limits`` the bounds are
    :data:`PLAUSIBLE_OVER_LIMIT` times the profile's velocity and current limits."""
    v_top = (
        MAX_PLAUSIBLE_SPEED_RAD_S
        if limits is None
        else PLAUSIBLE_OVER_LIMIT * limits.velocity_rad_s
    )
    i_top = MAX_PLAUSIBLE_CURRENT_A if limits is None else PLAUSIBLE_OVER_LIMIT * limits.current_a
    basis = "no feed axis" if limits is None else "the profile's limits"
    v = _peak(trace.velocity_rad_s)
    if math.isfinite(v) and v > v_top:
        raise IdentificationError(
            f"implausible velocity: velocity_rad_s reaches {v:.4g} rad/s ({v * 30 / math.pi:.3g} "
            f"rpm), above {v_top:.4g} rad/s ({basis}); is the column in counts/s or rpm instead "
            "of rad/s?"
        )
    for name in ("current_a", "current_cmd_a"):
        col = trace.get(name)
        i = _peak(col) if col is not None else 0.0
        if math.isfinite(i) and i > i_top:
            raise IdentificationError(
                f"implausible current: {name} reaches {i:.4g} A, above {i_top:.4g} A ({basis}); "
                "is the column in current counts or mA instead of A?"
            )


def current_loop_of(trace: Trace, fs_hz: float, tau_fallback_s: float) -> CurrentLoop:
    """The current loop identified from the trace's command and measured current; where the
    trace lacks one of them (or they do not identify it), the one its metadata state (the
    probe move's: :func:`~canfftune.identify.current_loop.loop_from_metadata`), else the
    profile's time constant."""
    cmd, meas = trace.get("current_cmd_a"), trace.get("current_a")
    if cmd is not None and meas is not None:
        valid = _valid(trace)
        cmd, meas = bridge_invalid(cmd, valid), bridge_invalid(meas, valid)
        try:
            return identify_current_loop(cmd, meas, fs_hz)
        except IdentificationError:
            pass
    stated = loop_from_metadata(trace.metadata, fs_hz)
    return stated if stated is not None else from_profile(tau_fallback_s, fs_hz)


def probe_current_loop(trace: Trace, fs_hz: float) -> CurrentLoop | None:
    """The current loop the probe move's trace identifies at the loop rate ``fs_hz`` [Hz]
    (source "probe"), None where it records no command or they do not identify it."""
    loop = current_loop_of(trace, fs_hz, math.nan)
    return dataclasses.replace(loop, source="probe") if loop.source == "identified" else None


def trace_velocity(trace: Trace) -> tuple[FloatArray, str]:
    """The velocity [rad/s] to fit and where it came from: the zero-phase central difference
    of ``position_rad`` when the trace has one (a drive's velocity is often the backward
    difference, half a sample late: about 0.3 % on J); else the velocity column, moved back
    by half a sample when the metadata say ``velocity: backward``."""
    valid = _valid(trace)
    x = trace.get("position_rad")
    dt = 1.0 / trace.fs_hz
    if x is not None and x.size > 1:
        xb = bridge_invalid(x, valid)
        if np.all(np.isfinite(xb)):
            return np.asarray(np.gradient(xb, dt), dtype=np.float64), "position"
    v = trace.velocity_rad_s
    if trace.metadata.get("velocity") == "backward" and v.size > 1:
        k = np.arange(v.size, dtype=np.float64)
        return np.asarray(np.interp(k + 0.5, k, v), dtype=np.float64), "column, re-timed"
    return v, "column"


def _valid(trace: Trace) -> NDArray[np.bool_] | None:
    col = trace.get("valid")
    return None if col is None else np.asarray(col != 0.0)


def _meta_float(trace: Trace, key: str) -> float | None:
    try:
        v = float(trace.metadata[key])
    except (KeyError, ValueError):
        return None
    return v if math.isfinite(v) and v > 0 else None


def trust_checks(
    trace: Trace,
    velocity_rad_s: FloatArray,
    fit: FitData,
    ident: Identification,
    loop: CurrentLoop,
    kt_nm_per_a: float,
    loop_hz: float | None,
) -> tuple[Check, ...]:
    """The checks of :mod:`canfftune.identify.trust` on one identified trace (the drive's loop
    rate ``loop_hz`` [Hz] if known)."""
    fs = trace.fs_hz
    valid = _valid(trace)
    ok = np.ones(len(trace), dtype=bool) if valid is None else valid
    currents = [
        np.abs(c[ok]) for c in (trace.get("current_a"), trace.get("current_cmd_a")) if c is not None
    ]
    top_a = max(float(np.max(c, initial=0.0)) for c in currents)
    block = max(1, int(math.ceil(4.0 * fs / ident.cutoff_hz)))
    slower = slower_than_loop(None if loop_hz is None else loop_hz / fs)
    out = j_phase_checks(fit, ident, block, proof=slower)
    out.append(acceleration_check(velocity_rad_s, fs, fit, ident, abs(kt_nm_per_a) * top_a, valid))
    measured, command = trace.get("current_a"), trace.get("current_cmd_a")
    if measured is not None:
        out.append(
            current_step_check(
                bridge_invalid(measured, valid),
                fs,
                loop.tau_s,
                top_a,
                None if command is None else bridge_invalid(command, valid),
                loop.dead_cycles,
            )
        )
    out.append(residual_check(fit))
    out += capture_checks(fs, ident.cutoff_hz, loop_hz, int((~ok).sum()), len(trace))
    return tuple(out)


def gains_of(
    params: tuple[float, float, float, float],
    units: DriveUnits,
    loop: CurrentLoop | None,
    with_lead: bool,
) -> Gains:
    """The gains (drive units) of ``params`` = (J, B, Mf, Ma) in SI, with the lead that
    cancels the current loop's lag if ``with_lead``."""
    j, b, mf, ma = params
    lead = loop.lead_s if with_lead and loop is not None else None
    return units.drive_gains(feedforward_gains(j, b, mf, ma, units.kt_nm_per_a, lead_s=lead))


def _invalid_first(err: IdentificationError, valid: FloatArray | None) -> IdentificationError:
    """The fit's failure ``err``, said first as the share of invalid samples where that is
    more than an identification trusts (what the fit then lacks is their doing, and its own
    advice, a longer or faster program, would not help)."""
    share = excess_invalid_share(valid)
    if share is None:
        return err
    return IdentificationError(
        f"the trace cannot be fitted: {100 * share:.1f} % of its samples are invalid (late "
        f"setpoints or frames the capture could not place), more than the "
        f"{100 * MAX_INVALID_SHARE:g} % an identification trusts; record it again on a less "
        f"loaded host or at a lower cycle rate (the fit: {err})"
    )


def identify_trace(
    trace: Trace,
    kt_nm_per_a: float,
    settings: FitSettings,
    units: DriveUnits | None = None,
    limits: Limits | None = None,
    with_lead: bool = False,
) -> Outcome:
    """Fit the trace (``kt_nm_per_a`` [N·m/A]); gains in the drive's units only if ``units``
    is given (through the drive's own Kt), with the
    feedforward lead that cancels the current loop's lag if ``with_lead`` (the drive has a lead
    parameter). A trace outside the plausible range (see :func:`check_plausible`) is refused
    before the fit; a trace captured slower than the drive's loop (``units`` or its metadata
    ``loop_hz``) is fitted with the jerk term (:mod:`~canfftune.identify.fit`)."""
    require_current(trace)
    if len(trace) < 2:
        raise IdentificationError(f"the trace has {len(trace)} rows; record the whole test program")
    check_plausible(trace, limits)
    fs_hz = trace.fs_hz
    if not PLAUSIBLE_FS_HZ[0] <= fs_hz <= PLAUSIBLE_FS_HZ[1]:
        raise IdentificationError(
            f"the trace is sampled at {fs_hz:.4g} Hz (from t_s), outside "
            f"{PLAUSIBLE_FS_HZ[0]:g}..{PLAUSIBLE_FS_HZ[1]:g} Hz; is t_s in "
            "seconds?"
        )
    velocity, source = trace_velocity(trace)
    loop_hz = units.fs_hz if units is not None else _meta_float(trace, "loop_hz")
    if slower_than_loop(None if loop_hz is None else loop_hz / fs_hz):
        settings = dataclasses.replace(settings, jerk_term=True)  # the aliased ripple's jerk
    try:
        ident, data = fit_axis(
            fs_hz,
            velocity,
            kt_nm_per_a,
            current_a=trace.get("current_a"),
            current_cmd_a=trace.get("current_cmd_a"),
            settings=settings,
            valid=_valid(trace),
        )
    except IdentificationError as err:
        raise _invalid_first(err, trace.get("valid")) from err
    loop = current_loop_of(trace, fs_hz, settings.current_loop_tau_s)
    checks = trust_checks(trace, velocity, data, ident, loop, kt_nm_per_a, loop_hz)
    gains = None
    if units is not None:
        values = tuple(e.value for e in ident.estimates)
        gains = gains_of(values, units, loop, with_lead)  # type: ignore[arg-type]
    lead = with_lead and units is not None
    return Outcome(ident, data, gains, loop, lead, checks, source)
