"""Checks on an identification itself: does the trace hold what the fit assumes?

A fit can be precise and wrong: a capture that misattributes samples, fills gaps, samples too
slowly for its filter or aliases the loop's ripple still gives a tight interval. These checks
look for what such a capture leaves behind, each as a :class:`Check` (name, value, limit,
passed):

- ``j_phases``: J fitted on the acceleration phases alone and on the deceleration phases alone
  (B, Mf, Ma held at the fit's values) agree within max(4 sigma, :data:`J_REL_TOL`);
- ``j_segments``: J fitted on each move alone agrees with the whole fit's within the same
  bound (the worst move is reported). On a capture slower than the loop (the loop ripples
  between samples and every sample sees it at the same phase: a bias on J, split a little
  between the phases) these two may be proven instead (``proof``): by the tracking error
  with the gains, which corrects J (:mod:`canfftune.workflow.validation`);
- ``acceleration``: no sample accelerates faster than the largest torque in the trace can
  (plus the measurement's own scatter): a sample from another instant;
- ``current_step``: no measured current changes faster between two samples than the current
  loop can move it;
- ``residual``: no stretch of the fit's residual stands out of its scatter (interpolated or
  shifted samples);
- ``invalid_share``: few samples marked invalid by the capture;
- ``capture_vs_cutoff`` and ``capture_vs_loop``: the capture rate against the filter's cutoff
  and against the drive's loop rate.

Pure numpy on the fit's conditioned data (:class:`~canfftune.identify.fit.FitData`); no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from .fit import FitData, Identification
from .signals import FloatArray, runs

#: J on sub-sets may differ by 4 standard errors or this share of J, whichever is larger
J_REL_TOL = 0.02
J_SIGMAS = 4.0
#: a sub-set of fewer samples with clear acceleration does not get its own J
MIN_SUBSET = 100
#: the acceleration counts where it exceeds this share of the largest one
ACC_SHARE = 0.1
#: the physical bounds get this margin, plus this many robust standard deviations of scatter
PHYSICAL_MARGIN = 0.5
SCATTER_SIGMAS = 8.0
#: the residual may reach this many robust standard deviations, or this share of the torque
RESIDUAL_SIGMAS = 10.0
RESIDUAL_SHARE = 0.05
#: at most this share of invalid samples
MAX_INVALID_SHARE = 0.02
#: the capture rate must be at least this many times the filter's cutoff
MIN_CAPTURE_PER_CUTOFF = 3.0
#: a capture may sample every n-th loop cycle, n a whole number up to this
MAX_CYCLES_PER_SAMPLE = 10.0


def excess_invalid_share(valid: FloatArray | None) -> float | None:
    """The share of the samples ``valid`` (a trace's valid column, 1 valid, 0 not; None: all
    valid) marks invalid where it is above :data:`MAX_INVALID_SHARE`, else None."""
    share = 0.0 if valid is None else float(np.mean(np.asarray(valid) < 0.5))
    return share if share > MAX_INVALID_SHARE else None


def slower_than_loop(cycles_per_sample: float | None) -> bool:
    """Whether a capture of ``cycles_per_sample`` drive loop cycles per sample (None: not
    known) sees the loop ripple between its samples at one phase (a bias on J)."""
    return cycles_per_sample is not None and cycles_per_sample > 1.5


Kind = Literal["max", "min"]


@dataclass(frozen=True)
class Check:
    """One check: ``value`` against ``limit`` (``kind`` "max": value <= limit passes, "min":
    value >= limit), in ``unit``; ``passed`` may also encode a rule the numbers alone do not
    (a whole number of loop cycles); ``proof``: a failure a proof on the axis may stand in for
    (J corrected from the tracking error with the gains)."""

    name: str
    value: float
    limit: float
    passed: bool
    unit: str = ""
    kind: Kind = "max"
    proof: bool = False

    def as_dict(self) -> dict[str, float | str | bool]:
        """``{name, value, limit, passed}`` for JSON (unit, kind and proof too)."""
        return {
            "name": self.name,
            "value": self.value,
            "limit": self.limit,
            "passed": self.passed,
            "unit": self.unit,
            "kind": self.kind,
            "proof": self.proof,
        }

    def text(self) -> str:
        """``name value op limit unit``, e.g. ``j_phases 3.2 % > 1 %``."""
        op = (
            ("<=" if self.passed else ">") if self.kind == "max" else (">=" if self.passed else "<")
        )
        unit = f" {self.unit}" if self.unit else ""
        return f"{self.name} {self.value:.3g}{unit} {op} {self.limit:.3g}{unit}"


def _check(
    name: str, value: float, limit: float, unit: str = "", kind: Kind = "max", proof: bool = False
) -> Check:
    ok = value <= limit if kind == "max" else value >= limit
    return Check(
        name, float(value), float(limit), bool(ok and math.isfinite(value)), unit, kind, bool(proof)
    )


def trusted(checks: Sequence[Check]) -> bool:
    """Every check passed."""
    return all(c.passed for c in checks)


def provable(checks: Sequence[Check]) -> bool:
    """Every check that failed is one a proof on the axis may stand in for (``proof``)."""
    return all(c.passed or c.proof for c in checks)


def failures(checks: Sequence[Check]) -> str:
    """The failed checks, ``; ``-separated (empty when all passed)."""
    return "; ".join(c.text() for c in checks if not c.passed)


def _robust_sigma(x: FloatArray) -> float:
    """1.4826 times the median absolute deviation: the scatter, blind to a few outliers."""
    if x.size == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def _j_subset(
    fit: FitData, ident: Identification, rows: NDArray[np.bool_], block: int
) -> tuple[float, float] | None:
    """J [kg·m²] and its standard error fitted on ``rows`` alone, the model's other terms (B,
    Mf, Ma, a jerk term) held."""
    a = fit.acceleration_rad_s2
    if a is None or int(rows.sum()) < MIN_SUBSET:
        return None
    ar = a[rows]
    r = fit.torque_nm[rows] - (fit.model_nm[rows] - ident.j_kgm2.value * ar)
    saa = float(ar @ ar)
    j = float(ar @ r) / saa
    g = ar * (r - j * ar)
    nb = g.size // block
    if nb >= 8:
        sums = g[: nb * block].reshape(nb, block).sum(axis=1)
        omega = float(sums @ sums) * g.size / (nb * block)
    else:
        omega = float(g @ g) * block
    return j, math.sqrt(omega) / saa


def _j_bound(j: float, se: float) -> float:
    return max(J_SIGMAS * se, J_REL_TOL * j)


def _accelerating(fit: FitData) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Kept samples that clearly speed up, and those that clearly slow down."""
    a, v = fit.acceleration_rad_s2, fit.velocity_rad_s
    if a is None or v is None:
        empty = np.zeros(fit.keep.size, dtype=bool)
        return empty, empty
    big = np.abs(a) > ACC_SHARE * float(np.max(np.abs(a[fit.keep]), initial=0.0))
    up = fit.keep & big & (a * v > 0)
    down = fit.keep & big & (a * v < 0)
    return up, down


def j_phase_checks(
    fit: FitData, ident: Identification, block: int, proof: bool = False
) -> list[Check]:
    """``j_phases`` and ``j_segments`` (module docstring); relative values [%]; ``proof``: the
    capture is slower than the loop (their failure may be proven on the axis)."""
    j = ident.j_kgm2.value
    out: list[Check] = []
    up, down = _accelerating(fit)
    ja, jd = _j_subset(fit, ident, up, block), _j_subset(fit, ident, down, block)
    if ja is not None and jd is not None:
        diff = abs(ja[0] - jd[0])
        bound = max(J_SIGMAS * math.hypot(ja[1], jd[1]), J_REL_TOL * j)
        out.append(_check("j_phases", 100 * diff / j, 100 * bound / j, "%", proof=proof))
    worst: tuple[float, float] | None = None
    for run in runs(fit.keep):  # one per move between standstills
        rows = np.zeros_like(fit.keep)
        rows[run] = True
        sub = _j_subset(fit, ident, rows & (up | down), block)
        if sub is None:
            continue
        score = (abs(sub[0] - j), _j_bound(j, sub[1]))
        if worst is None or score[0] / score[1] > worst[0] / worst[1]:
            worst = score
    if worst is not None:
        out.append(_check("j_segments", 100 * worst[0] / j, 100 * worst[1] / j, "%", proof=proof))
    return out


def acceleration_check(
    velocity_rad_s: FloatArray,
    fs_hz: float,
    fit: FitData,
    ident: Identification,
    peak_torque_nm: float,
    valid: NDArray[np.bool_] | None = None,
) -> Check:
    """``acceleration``: the largest raw acceleration [rad/s²] (central difference of the
    velocity the fit used; where ``valid`` is given, only at samples with two valid ones either
    side: a velocity from position is itself a central difference, and next to an invalid
    stretch it comes from the bridge across it; the torque is taken at valid samples) against
    what the largest torque in the trace can do to the identified inertia, with
    :data:`PHYSICAL_MARGIN`, plus :data:`SCATTER_SIGMAS` robust standard deviations of the raw
    acceleration about the filtered one."""
    raw = np.gradient(np.asarray(velocity_rad_s, dtype=np.float64), 1.0 / fs_hz)
    filt = fit.acceleration_rad_s2
    if valid is not None and valid.shape == raw.shape and not valid.all():
        inner = ndimage.minimum_filter1d(valid.astype(np.uint8), size=5, mode="nearest") > 0
        if inner.any():
            raw = raw[inner]
            filt = None if filt is None else filt[inner]
    j = abs(ident.j_kgm2.value)
    loss = abs(ident.mf_nm.value) + abs(ident.ma_nm.value)
    loss += abs(ident.b_nms_per_rad.value) * float(np.max(np.abs(velocity_rad_s)))
    physical = (peak_torque_nm + loss) / j if j > 0 else math.inf
    scatter = _robust_sigma(raw - filt) if filt is not None else 0.0
    limit = physical * (1.0 + PHYSICAL_MARGIN) + SCATTER_SIGMAS * scatter
    return _check("acceleration", float(np.max(np.abs(raw))), limit, "rad/s²")


def current_step_check(
    current_a: FloatArray,
    fs_hz: float,
    tau_s: float,
    top_a: float,
    command_a: FloatArray | None = None,
    dead_cycles: int = 0,
) -> Check:
    """``current_step``: how far the measured current [A] jumps from where the current loop
    (first order, time constant ``tau_s`` [s]) can take it in one cycle. With the command
    [A] recorded, against the loop's one-step prediction from the previous current and the
    command (``dead_cycles`` late); the limit is :data:`SCATTER_SIGMAS` robust standard
    deviations of that prediction's error, or 2 % of the largest current. Without it, the
    step between two samples against 2·top·(1 - exp(-T/tau)) with :data:`PHYSICAL_MARGIN`
    (``top_a`` the largest current [A]) plus the scatter."""
    i = np.asarray(current_a, dtype=np.float64)
    reach = 1.0 - math.exp(-1.0 / (fs_hz * tau_s)) if tau_s > 0 else 1.0
    if command_a is not None and i.size > dead_cycles + 2:
        u = np.asarray(command_a, dtype=np.float64)
        lag = dead_cycles + 1
        miss = i[lag:] - ((1.0 - reach) * i[lag - 1 : -1] + reach * u[: u.size - lag])
        limit = max(SCATTER_SIGMAS * _robust_sigma(miss), 0.02 * top_a)
        return _check("current_step", float(np.max(np.abs(miss))), limit, "A")
    step = np.abs(np.diff(i))
    scatter = _robust_sigma(np.diff(i, 2)) / math.sqrt(6.0) if i.size > 2 else 0.0
    limit = 2.0 * top_a * reach * (1.0 + PHYSICAL_MARGIN) + SCATTER_SIGMAS * scatter
    return _check("current_step", float(np.max(step, initial=0.0)), limit, "A")


def residual_check(fit: FitData) -> Check:
    """``residual``: the largest |measured - model| torque [N·m] on the kept samples against
    :data:`RESIDUAL_SIGMAS` robust standard deviations of it or :data:`RESIDUAL_SHARE` of the
    largest torque, whichever is larger."""
    r = (fit.torque_nm - fit.model_nm)[fit.keep]
    peak = float(np.max(np.abs(fit.torque_nm[fit.keep]), initial=0.0))
    limit = max(RESIDUAL_SIGMAS * _robust_sigma(r), RESIDUAL_SHARE * peak)
    return _check("residual", float(np.max(np.abs(r), initial=0.0)), limit, "N·m")


def capture_checks(
    fs_hz: float, cutoff_hz: float, loop_hz: float | None, invalid: int, total: int
) -> list[Check]:
    """``invalid_share`` [%], ``capture_vs_cutoff`` (capture rate / cutoff) and, with the
    drive's loop rate ``loop_hz`` [Hz], ``capture_vs_loop`` (loop cycles per sample, a whole
    number from 1 to :data:`MAX_CYCLES_PER_SAMPLE`)."""
    out = [
        _check("invalid_share", 100.0 * invalid / max(total, 1), 100.0 * MAX_INVALID_SHARE, "%"),
        _check("capture_vs_cutoff", fs_hz / cutoff_hz, MIN_CAPTURE_PER_CUTOFF, "", "min"),
    ]
    if loop_hz is not None and math.isfinite(loop_hz) and loop_hz > 0:
        n = loop_hz / fs_hz
        whole = abs(n - round(n)) <= 1e-3 * max(n, 1.0) and round(n) >= 1
        c = _check("capture_vs_loop", n, MAX_CYCLES_PER_SAMPLE, "cycles/sample")
        out.append(Check(c.name, c.value, c.limit, c.passed and whole, c.unit, c.kind))
    return out
