"""Least-squares identification of J, B, Mf, Ma (paper eq. 5-6), pure numpy/scipy, SI units.

    Kt*Iq = J*dw/dt + B*w + Mf*sign(w) + Ma        (one row per kept sample)

Current and velocity pass through the same zero-phase low-pass, and so does the sign column
(the filter is linear, so the filtered equation holds exactly wherever the raw one does).
Samples at or near standstill are dropped with a guard band; the system is solved by QR (never
the normal equations). Standard errors account for the filter's correlation of the residuals
(batch means over blocks several filter lengths long).

A capture slower than the drive's loop (``FitSettings.jerk_term``: a CSP drive sampled once per
SYNC while it interpolates between setpoints) samples the current's ripple between two SYNCs
at one phase. That ripple aliases to a term proportional to the acceleration (folded into J,
which the proven gains' refinement corrects from the tracking error) and one proportional to
the jerk, which the fit then gets a regressor of its own for (the derivative of the filtered
acceleration). Left out, the jerk term leaks into the friction: the kept samples cut the jerk
phases at the starts, so the jerk does not average out along a move. Measured on the
simulated standard drive, noise-free: Mf +0.40 % -> +0.16 % and B +0.05 % -> -0.00 % at 250 Hz,
Mf +0.03 % -> +0.00 % at 500 Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from ..errors import IdentificationError
from .lsq import Solution, solve_qr
from .settings import FitSettings
from .signals import (
    FloatArray,
    bridge_invalid,
    current_loop_model,
    derivative,
    keep_mask,
    lowpass_zero_phase,
    valid_mask,
)

#: the current that was fitted: measured, or the command through the current-loop model
FittedCurrent = Literal["measured", "command-model"]

PARAMETER_NAMES = ("J_kgm2", "B_nms_per_rad", "Mf_nm", "Ma_nm")
PARAMETER_UNITS = ("kg·m²", "N·m·s/rad", "N·m", "N·m")
#: t-quantile for 95 % two-sided intervals (large-sample)
Z95 = 1.959963984540054
MIN_SAMPLES = 200
#: a rough fit (the probe move) still needs this many usable samples: more than a few per
#: parameter, or the solve has nothing to stand on
MIN_ROUGH_SAMPLES = 20
MIN_PER_DIRECTION = 50
MAX_CONDITION = 1e4
#: a fit explaining less of the torque's variance than this is refused
MIN_R2 = 0.5
#: no model term may reach more than this many times the largest measured torque
MAX_TERM_RATIO = 20.0


@dataclass(frozen=True)
class Estimate:
    """One identified parameter: value, standard error and 95 % interval, SI units."""

    value: float
    stderr: float

    @property
    def ci95(self) -> tuple[float, float]:
        """95 % interval (large-sample), SI units."""
        return (self.value - Z95 * self.stderr, self.value + Z95 * self.stderr)


@dataclass(frozen=True)
class Identification:
    """Identified mechanics of the axis with fit diagnostics (SI units).

    ``current`` says which current was fitted: "measured" or "command-model" (the command passed
    through the current-loop model).
    """

    j_kgm2: Estimate
    b_nms_per_rad: Estimate
    mf_nm: Estimate
    ma_nm: Estimate
    r2: float
    rms_nm: float
    cond: float
    samples_used: int
    samples_excluded: int
    current: FittedCurrent
    cutoff_hz: float
    fs_hz: float
    #: the coefficient of the jerk regressor [N·m per rad/s³] (:class:`FitSettings`
    #: ``jerk_term``: the aliased ripple of a slow capture; None: not fitted)
    jerk_term: Estimate | None = None

    @property
    def estimates(self) -> tuple[Estimate, Estimate, Estimate, Estimate]:
        """J, B, Mf, Ma in that order."""
        return (self.j_kgm2, self.b_nms_per_rad, self.mf_nm, self.ma_nm)

    def values(self) -> dict[str, float]:
        """The values by JSON name (``J_kgm2``, ...), SI units."""
        return {k: e.value for k, e in zip(PARAMETER_NAMES, self.estimates, strict=True)}

    def stderrs(self) -> dict[str, float]:
        """The standard errors by JSON name, SI units."""
        return {k: e.stderr for k, e in zip(PARAMETER_NAMES, self.estimates, strict=True)}


@dataclass(frozen=True)
class FitData:
    """The conditioned signals the fit used (for plots and the checks of
    :mod:`canfftune.identify.trust`): torque measured vs model [N·m], the samples kept, and the
    filtered velocity [rad/s], acceleration [rad/s²] and sign column."""

    t_s: FloatArray
    torque_nm: FloatArray
    model_nm: FloatArray
    keep: NDArray[np.bool_]
    velocity_rad_s: FloatArray | None = None
    acceleration_rad_s2: FloatArray | None = None
    sign: FloatArray | None = None


def _require_finite(name: str, x: FloatArray) -> None:
    bad = ~np.isfinite(x)
    if bad.any():
        k = int(np.argmax(bad))
        raise IdentificationError(
            f"{name} has {int(bad.sum())} NaN/inf values (first at sample {k}); "
            "repair or re-record the trace"
        )


def choose_current(
    current_a: FloatArray | None, command_a: FloatArray | None, fs_hz: float, settings: FitSettings
) -> tuple[FloatArray, FittedCurrent]:
    """The current to fit [A] and its name ("measured" or "command-model")."""
    want = settings.current
    if want in ("auto", "measured") and current_a is not None:
        return np.asarray(current_a, dtype=np.float64), "measured"
    if want == "measured":
        raise IdentificationError(
            "the trace has no measured current (current_a); record it, "
            'or choose current = "command"'
        )
    if command_a is None:
        raise IdentificationError(
            "the trace has neither measured current (current_a) nor a "
            "current command (current_cmd_a); record one of them"
        )
    cmd = np.asarray(command_a, dtype=np.float64)
    return current_loop_model(cmd, fs_hz, settings.current_loop_tau_s), "command-model"


def _check_plausible(a_mat: FloatArray, torque_nm: FloatArray, x: FloatArray, r2: float) -> None:
    """Refuse a fit the data cannot mean: R² below :data:`MIN_R2`, or a term (J*a, B*w, Mf, Ma,
    the jerk term) larger than :data:`MAX_TERM_RATIO` times the largest measured torque (terms
    that cancel each other: columns in the wrong units or not time-aligned)."""
    if not r2 >= MIN_R2:
        raise IdentificationError(
            f"the model explains too little of the torque (R² = {r2:.3g} < {MIN_R2:g}): current "
            "and velocity do not fit together; check units (rad/s, A), Kt, the current column "
            "and the time alignment"
        )
    t_peak = max(float(torque_nm.max()), -float(torque_nm.min()))
    peaks = np.maximum(a_mat.max(axis=0), -a_mat.min(axis=0))
    names = ("J*a", "B*w", "Mf", "Ma", "jerk")[: x.size]
    for name, peak, value in zip(names, peaks, x, strict=True):
        term = abs(float(value)) * float(peak)
        if not term <= MAX_TERM_RATIO * t_peak:
            raise IdentificationError(
                f"implausible fit: the {name} term reaches {term:.4g} N·m, more than "
                f"{MAX_TERM_RATIO:g} times the largest measured torque {t_peak:.4g} N·m; check "
                "units (rad/s, A) and Kt"
            )


@dataclass(frozen=True)
class _Conditioned:
    """The filtered signals of a trace and the samples kept for the fit."""

    torque_nm: FloatArray
    velocity_rad_s: FloatArray
    sign: FloatArray
    acceleration_rad_s2: FloatArray
    keep: NDArray[np.bool_]
    current: FittedCurrent
    #: the jerk regressor [rad/s³] (None: the fit has none)
    jerk_rad_s3: FloatArray | None = None


def _bridged(
    velocity_rad_s: FloatArray,
    currents: tuple[FloatArray | None, FloatArray | None],
    ok: NDArray[np.bool_] | None,
) -> tuple[FloatArray, tuple[FloatArray | None, FloatArray | None]]:
    """Velocity and currents with their invalid samples bridged (:func:`bridge_invalid`)."""
    if ok is not None and ok.shape != np.shape(velocity_rad_s):
        raise IdentificationError(
            f"valid has {ok.size} samples, velocity {np.size(velocity_rad_s)}"
        )
    a, c = currents
    return bridge_invalid(velocity_rad_s, ok), (
        None if a is None else bridge_invalid(a, ok),
        None if c is None else bridge_invalid(c, ok),
    )


def _check_inputs(
    fs_hz: float,
    w: FloatArray,
    kt_nm_per_a: float,
    currents: tuple[FloatArray | None, FloatArray | None],
    s: FitSettings,
) -> None:
    """Refuse data the fit cannot use (too short, non-finite, mismatched, bad cutoff)."""
    if w.ndim != 1 or w.size < MIN_SAMPLES:
        raise IdentificationError(
            f"the trace has {w.size} samples; at least {MIN_SAMPLES} are "
            "needed (record the whole test program)"
        )
    if not (math.isfinite(fs_hz) and fs_hz > 0 and math.isfinite(kt_nm_per_a) and kt_nm_per_a != 0):
        raise IdentificationError(
            f"Fs = {fs_hz} Hz and Kt = {kt_nm_per_a} N·m/A must be finite and non-zero"
        )
    if not 0 < s.cutoff_hz < 0.5 * fs_hz:
        raise IdentificationError(
            f"cutoff {s.cutoff_hz} Hz must lie between 0 and Fs/2 = {0.5 * fs_hz} Hz"
        )
    _require_finite("velocity_rad_s", w)
    for name, x in zip(("current_a", "current_cmd_a"), currents, strict=True):
        if x is not None:
            if np.shape(x) != w.shape:
                raise IdentificationError(f"{name} has {np.size(x)} samples, velocity {w.size}")
            _require_finite(name, np.asarray(x, dtype=np.float64))


def _condition(
    fs_hz: float,
    w: FloatArray,
    kt_nm_per_a: float,
    i: FloatArray,
    which: FittedCurrent,
    s: FitSettings,
    valid: NDArray[np.bool_] | None = None,
) -> _Conditioned:
    """Filter torque, velocity and the sign column alike, differentiate, and keep the samples
    away from standstill, from invalid samples (``ok`` False) and from the filter's start-up at
    both ends."""
    dt = 1.0 / fs_hz
    filt = lowpass_zero_phase(np.vstack([kt_nm_per_a * i, w]), fs_hz, s.cutoff_hz, s.filter_order)
    torque, wf = filt[0], filt[1]
    sign = np.sign(wf)
    sf = lowpass_zero_phase(sign, fs_hz, s.cutoff_hz, s.filter_order) if s.filter_sign else sign
    acc = derivative(wf, dt)
    jerk = derivative(acc, dt) if s.jerk_term else None
    guard = int(math.ceil(s.guard_s * fs_hz))
    keep = keep_mask(wf, s.min_speed_rad_s, guard)
    edge = int(math.ceil(fs_hz / s.cutoff_hz))  # filter start-up transients at both ends
    keep[:edge] = False
    keep[-edge:] = False
    if valid is not None and not bool(np.all(valid)):
        # an invalid sample and the filter's reach around it, two periods of the cutoff (bridged,
        # not measured: a bridge over a stall is a straight line where the axis stopped)
        bad = ndimage.maximum_filter1d((~valid).astype(np.uint8), size=4 * edge + 1)
        keep &= ~bad.astype(bool)
    return _Conditioned(torque, wf, sf, acc, keep, which, jerk)


def _check_samples(c: _Conditioned, s: FitSettings) -> None:
    """A full fit: :func:`_check_excitation`; a rough one (the probe's): at least
    :data:`MIN_ROUGH_SAMPLES` usable samples."""
    if not s.rough:
        _check_excitation(c, s)
        return
    n_keep = int(c.keep.sum())
    if n_keep < MIN_ROUGH_SAMPLES:
        raise IdentificationError(
            f"only {n_keep} samples are left to fit (moving, valid and away from the filter's "
            f"start-up; at least {MIN_ROUGH_SAMPLES} needed)"
        )


def _check_excitation(c: _Conditioned, s: FitSettings) -> None:
    """Enough fast samples, motion both ways, and a constant-velocity phase."""
    keep, wf = c.keep, c.velocity_rad_s
    n_keep = int(keep.sum())
    if n_keep < MIN_SAMPLES:
        raise IdentificationError(
            f"only {n_keep} samples move faster than {s.min_speed_rad_s} rad/s away from "
            f"standstill (at least {MIN_SAMPLES} needed); use a longer/faster test program or a "
            "lower min_speed_rad_s / guard_s"
        )
    n_pos = int(np.count_nonzero(wf[keep] > 0))
    if min(n_pos, n_keep - n_pos) < MIN_PER_DIRECTION:
        raise IdentificationError(
            f"no reversal: {n_pos} samples move forward, {n_keep - n_pos} backward; Coulomb "
            "friction and constant torque need motion in both directions (out-and-back moves)"
        )
    a_k = c.acceleration_rad_s2[keep]
    steady = np.abs(a_k) < 0.05 * float(np.max(np.abs(a_k)))
    if int(np.count_nonzero(steady)) < max(MIN_PER_DIRECTION, 0.05 * n_keep):
        raise IdentificationError(
            "no constant-velocity phase: viscous friction needs the axis to cruise at constant "
            "speed; use segments long enough to reach their velocity"
        )


def _solve(a_mat: FloatArray, b_vec: FloatArray, block: int) -> Solution:
    """:func:`~.lsq.solve_qr`, refused where a regressor is zero or the regressors do not
    separate the parameters."""
    if not np.all(np.any(a_mat != 0.0, axis=0)):
        raise IdentificationError(
            "a regressor is identically zero; the program does not excite "
            "the axis (no acceleration or no motion)"
        )
    sol = solve_qr(a_mat, b_vec, block)
    if not sol.cond < MAX_CONDITION:
        raise IdentificationError(
            f"ill-conditioned fit (condition number {sol.cond:.3g} > {MAX_CONDITION:g}): the "
            "program does not separate inertia, viscous and Coulomb friction; vary speed and "
            "acceleration across segments"
        )
    return sol


def _check_signs(sol: Solution) -> None:
    """An inertia must be positive, a viscous friction not clearly negative."""
    j, b = float(sol.x[0]), float(sol.x[1])
    if j <= 0:
        raise IdentificationError(
            f"implausible inertia J = {j:.4g} kg·m² (must be > 0): check the sign and unit of "
            "Kt, current and velocity (rad/s, A)"
        )
    if b < 0 and -b > 3.0 * float(sol.se[1]):
        raise IdentificationError(
            f"implausible viscous friction B = {b:.4g} N·m·s/rad (negative): check velocity units "
            "(rad/s) and that current and velocity are time-aligned"
        )


def _columns(c: _Conditioned) -> list[FloatArray]:
    """The regressors, whole: acceleration, velocity, sign, 1, and the jerk where fitted."""
    one = np.ones_like(c.velocity_rad_s)
    cols = [c.acceleration_rad_s2, c.velocity_rad_s, c.sign, one]
    return cols if c.jerk_rad_s3 is None else [*cols, c.jerk_rad_s3]


def _regressors(c: _Conditioned) -> tuple[FloatArray, FloatArray]:
    """The kept rows of the regressors (one Fortran column each, :func:`_columns`) and of the
    torque."""
    keep = c.keep
    cols = _columns(c)
    a_mat = np.empty((int(keep.sum()), len(cols)), order="F")
    for j, col in enumerate(cols):
        np.compress(keep, col, out=a_mat[:, j])
    return a_mat, c.torque_nm[keep]


def fit_axis(
    fs_hz: float,
    velocity_rad_s: FloatArray,
    kt_nm_per_a: float,
    current_a: FloatArray | None = None,
    current_cmd_a: FloatArray | None = None,
    settings: FitSettings | None = None,
    valid: FloatArray | NDArray[np.bool_] | None = None,
) -> tuple[Identification, FitData]:
    """Identify J [kg·m²], B [N·m·s/rad], Mf [N·m], Ma [N·m] from uniformly sampled velocity
    [rad/s] at ``fs_hz`` [Hz] and current [A] (measured, or the command, see
    :func:`choose_current`) with the torque constant ``kt_nm_per_a`` [N·m/A]. Samples whose
    ``valid`` is 0 (a motion path could not attribute them) are bridged before the filter and
    left out of the fit with the filter's reach either side.

    Raises IdentificationError, with what to change, when the data cannot identify the axis.
    """
    s = settings or FitSettings()
    ok = valid_mask(valid)
    w, cur = _bridged(velocity_rad_s, (current_a, current_cmd_a), ok)
    _check_inputs(fs_hz, w, kt_nm_per_a, cur, s)
    i, which = choose_current(cur[0], cur[1], fs_hz, s)
    c = _condition(fs_hz, w, kt_nm_per_a, i, which, s, ok)
    _check_samples(c, s)
    n_keep = int(c.keep.sum())
    a_mat, b_vec = _regressors(c)
    sol = _solve(a_mat, b_vec, max(1, int(math.ceil(4.0 * fs_hz / s.cutoff_hz))))
    _check_signs(sol)
    _check_plausible(a_mat, b_vec, sol.x, sol.r2)
    est = [Estimate(float(v), float(e)) for v, e in zip(sol.x, sol.se, strict=True)]
    jerk = est[4] if len(est) > 4 else None
    ident = Identification(
        j_kgm2=est[0],
        b_nms_per_rad=est[1],
        mf_nm=est[2],
        ma_nm=est[3],
        r2=sol.r2,
        rms_nm=math.sqrt(sol.rss / n_keep),
        cond=sol.cond,
        samples_used=n_keep,
        samples_excluded=int(w.size - n_keep),
        current=c.current,
        cutoff_hz=s.cutoff_hz,
        fs_hz=fs_hz,
        jerk_term=jerk,
    )
    model = np.column_stack(_columns(c)) @ sol.x
    data = FitData(
        t_s=np.arange(w.size, dtype=np.float64) * (1.0 / fs_hz),
        torque_nm=c.torque_nm,
        model_nm=model,
        keep=c.keep,
        velocity_rad_s=c.velocity_rad_s,
        acceleration_rad_s2=c.acceleration_rad_s2,
        sign=c.sign,
    )
    return ident, data
