"""Gains proven on the axis: predict the validation, refine from the measured tracking error,
keep or refuse (docs/method.md, "Proving the gains").

1. From the identification run (no feedforward) the loop's response from torque to tracking
   error is fitted (:func:`fit_loop`), with the torque the identified model needed.
2. The error the new gains should leave is predicted: the loop's answer to the torque the
   feedforward misses by its timing (:func:`canfftune.identify.refine.predict_error`, with the
   motion path's own :class:`~canfftune.identify.refine.FeedforwardBasis`), plus the part of
   the error the loop model does not explain (noise, quantisation).
3. Each validation with feedforward is a :class:`Trial`: its measured error is regressed on the
   basis signals through the loop (:func:`canfftune.identify.refine.correction`), and while the
   correction is significant, pays (auto) and the last iteration paid, the corrected
   parameters are the next trial's (:meth:`Prover.next_params`). Trials are compared by the
   error their gains left: the measured error less the loop's ringing after the move's starts
   (its free responses, fitted with the correction), which depends on when the host began the
   move after enabling, not on the gains.
4. The best trial's gains stay only if its tracking ratio reaches :data:`MIN_SHARE` of the
   predicted one (:meth:`Prover.verdict`), the prediction counting the loop's state at the
   starts the move had.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from ..drive.recording import Recording
from ..drive.units import DriveUnits
from ..errors import IdentificationError, ValidationError
from ..identify.fit import PARAMETER_NAMES, Z95
from ..identify.loop import (
    LoopResponse,
    fit_loop_response,
    long_runs,
    loop_residual,
    needed_torque,
)
from ..identify.refine import Correction, FeedforwardBasis, Params, correction, predict_error
from ..identify.refine import moving_rows as linear_rows
from ..identify.signals import current_loop_model
from ..identify.trust import Check, slower_than_loop
from ..traces.trace import Trace
from .analysis import Outcome
from .defaults import MAX_REFINE
from .tracking import tracking_of, undisturbed

#: a validation must cut the peak error at least this share as much as predicted
MIN_SHARE = 0.5
#: refinement stops when an iteration improves (or would improve) the peak by less than this
MIN_IMPROVEMENT = 0.1
#: a correction is applied only if one of its parameters moves by this many standard errors
Z_REFINE = 4.0
#: ... and a trial moves no parameter by more than this share of its value: a larger correction
#: is scaled down to it (its direction kept; the next iteration, proven first, goes on)
MAX_STEP = 0.5
#: a correction that moves J by at least this share of it is applied even where it would not
#: cut the peak error by MIN_IMPROVEMENT (the peak is the host's glitches', or the timing's)
MIN_J_STEP = 0.005
#: where J must be proven on the axis, the kept trial's tracking error may put it this share off
PROVEN_J_SHARE = 0.01
#: samples this long either side of a standstill are left out of the refinement [s]
GUARD_S = 0.004
#: the loop response must explain this share of the identification run's tracking error
MIN_LOOP_R2 = 0.99


@dataclass(frozen=True)
class LoopModel:
    """The loop's response from torque [N·m] to tracking error [rad] and the part of the
    error it does not explain on the run it was fitted to: its peak and RMS [rad]."""

    response: LoopResponse
    floor_peak_rad: float
    floor_rms_rad: float

    def check(self) -> Check:
        """``loop_response``: the share of the error's variance the response explains."""
        r2 = self.response.sim_r2
        return Check("loop_response", r2, MIN_LOOP_R2, r2 >= MIN_LOOP_R2, "", "min")


def fit_loop(
    trace: Trace,
    nominal: FeedforwardBasis,
    out: Outcome,
    kt_nm_per_a: float,
    params: Params | None = None,
    setpoint: NDArray[np.int64] | None = None,
) -> LoopModel:
    """The loop model from the identification ``trace`` (demand, actual position, current; no
    feedforward, from the instant of enabling) and the ``nominal`` basis of its program, with
    ``params`` (default: the identified parameters of ``out``); ``setpoint``: the setpoints the
    drive held (:meth:`~canfftune.identify.refine.FeedforwardBasis.latched`: a late one is a
    known input to the loop). IdentificationError if no stable model explains it."""
    demand, actual = trace.get("position_demand_rad"), trace.get("position_rad")
    current = trace.get("current_a")
    if current is None and out.current_loop is not None:
        cmd = trace.get("current_cmd_a")
        if cmd is not None:
            current = current_loop_model(cmd, trace.fs_hz, out.current_loop.tau_s)
    if demand is None or actual is None:
        raise ValidationError("the identification run has no position demand and actual")
    nominal = nominal.at(trace.fs_hz, demand.size).latched(setpoint)
    e = demand - actual + nominal.offset_rad()  # the error the loop answers (demand offset)
    if params is None:
        params = tuple(out.ident.values().values())  # type: ignore[assignment]
    torque = needed_torque(
        params,  # type: ignore[arg-type]
        nominal.nominal[:, 0],
        nominal.nominal[:, 1],
        actual,
        None if current is None else kt_nm_per_a * current,
    )
    ok = undisturbed(trace.get("valid"), trace.fs_hz)
    rows = np.ones(e.size, dtype=bool) if ok is None else long_runs(ok)
    resp = fit_loop_response(torque, e, trace.fs_hz, rows=rows)
    resid = loop_residual(resp, torque, e, rows)[rows]
    return LoopModel(resp, float(np.max(np.abs(resid))), float(np.sqrt(np.mean(resid**2))))


@dataclass(frozen=True)
class Trial:
    """One validation move with feedforward: the parameters (SI) whose gains (drive units) it
    ran with, its peak and RMS tracking error [counts], the peak predicted from the loop model
    with the loop's state at the move's starts as the move showed it (a start after enabling
    or a standstill leaves the loop ringing, whatever the gains), the correction its error asks
    for, the peak predicted before it ran (every start from rest) and the peak of the error
    the gains left (the measured error less that ringing; NaN without a correction)
    [counts]; ``glitched``: a setpoint came late while the axis moved (the measured peak holds
    the loop's answer to the host, not only to the gains)."""

    params: Params
    gains: dict[str, float | int]
    peak_counts: float
    rms_counts: float
    predicted_peak_counts: float
    correction: Correction | None
    predicted_from_rest_counts: float = math.nan
    gains_peak_counts: float = math.nan
    glitched: bool = False

    @property
    def on_gains_left(self) -> bool:
        """Whether the proof judges what the gains left: a glitched move whose correction says
        what that is (the loop's state after each glitch fitted free)."""
        return self.glitched and math.isfinite(self.gains_peak_counts)

    @property
    def judged(self) -> tuple[float, float]:
        """The peak [counts] the proof judges and the one predicted for it: measured and
        predicted with this move's starts; :attr:`on_gains_left`, what the gains left against
        the peak predicted from rest."""
        if self.on_gains_left:
            return self.gains_peak_counts, self.predicted_from_rest_counts
        return self.peak_counts, self.predicted_peak_counts

    @property
    def comparable_counts(self) -> float:
        """The peak [counts] trials are compared by: what the gains left where it is known
        (the ringing after the starts differs from move to move with the host's timing), else
        the measured peak."""
        return self.gains_peak_counts if math.isfinite(self.gains_peak_counts) else self.peak_counts

    def as_dict(self) -> dict[str, Any]:
        """For JSON (SI parameters by name)."""
        return {
            "parameters": dict(zip(PARAMETER_NAMES, self.params, strict=True)),
            "gains": dict(self.gains),
            "peak_counts": self.peak_counts,
            "rms_counts": self.rms_counts,
            "predicted_peak_counts": self.predicted_peak_counts,
            "predicted_from_rest_counts": self.predicted_from_rest_counts,
            "gains_peak_counts": None
            if math.isnan(self.gains_peak_counts)
            else self.gains_peak_counts,
            "feedforward_timing_s": None
            if self.correction is None or math.isnan(self.correction.timing_s)
            else self.correction.timing_s,
            "correction": None if self.correction is None else self.correction.as_dict(),
            "glitched": self.glitched,
            "expected_gain": None if self.correction is None else self.correction.expected_gain,
        }


@dataclass(frozen=True)
class Proof:
    """What the validations showed: the trials, which one's gains stay (``kept``), the peak
    error without feedforward [counts], the predicted and measured tracking ratios of the kept
    trial (of what its gains left where the host was late while it moved: :attr:`Trial.judged`)
    and their share, whether the gains stay (``passed``), the refinement's limit and why it
    stopped."""

    trials: tuple[Trial, ...]
    kept: int
    peak_before_counts: float
    predicted_ratio: float
    measured_ratio: float
    share: float
    passed: bool
    refine_limit: int
    stopped: str
    identified: Params
    identified_stderr: Params
    loop_r2: float = field(default=math.nan)
    #: the failed checks on the identification this proof stands in for
    covers: tuple[Check, ...] = ()
    #: where J must be proven on the axis (those checks failed, or the capture is slower than
    #: the drive's loop: its ripple biases the fit's J): how far [share of J] the kept trial's
    #: tracking error puts J at least (95 %) from what its gains used (``passed`` only within
    #: :data:`PROVEN_J_SHARE`); None: not needed
    j_off: float | None = None

    @property
    def used(self) -> Trial:
        """The trial whose gains stay in the drive."""
        return self.trials[self.kept]

    def refined(self) -> dict[str, dict[str, Any]]:
        """Per parameter: identified value and interval, the tracking error's estimate (the
        parameters used plus the kept trial's correction) with its interval, the value used
        and whether the tracking error could estimate it."""
        used = self.used
        c = used.correction
        out: dict[str, dict[str, Any]] = {}
        for k, name in enumerate(PARAMETER_NAMES):
            fitted = c is not None and c.fitted[k]
            est = used.params[k] + (c.delta[k] if c is not None and fitted else 0.0)
            se = c.stderr[k] if c is not None and fitted else math.nan
            ise = self.identified_stderr[k]
            out[name] = {
                "identified": self.identified[k],
                "identified_ci95": [self.identified[k] - Z95 * ise, self.identified[k] + Z95 * ise],
                "refined": est if fitted else None,
                "refined_ci95": [est - Z95 * se, est + Z95 * se] if fitted else None,
                "used": used.params[k],
                "fitted": fitted,
            }
        return out

    def as_dict(self) -> dict[str, Any]:
        """The ``validation`` object of ``tune --json``."""
        return {
            "trials": [t.as_dict() for t in self.trials],
            "kept_trial": self.kept,
            "judged": "gains_left" if self.used.on_gains_left else "measured",
            "used": "identified" if self.kept == 0 else "refined",
            "peak_before_counts": self.peak_before_counts,
            "predicted_peak_counts": self.used.predicted_peak_counts,
            "predicted_ratio": self.predicted_ratio,
            "measured_ratio": self.measured_ratio,
            "share": self.share,
            "min_share": MIN_SHARE,
            "passed": self.passed,
            "refine": {
                "limit": self.refine_limit,
                "iterations": len(self.trials) - 1,
                "stopped": self.stopped,
                "min_improvement": MIN_IMPROVEMENT,
            },
            "loop_response_r2": self.loop_r2,
            "covers": [c.as_dict() for c in self.covers],
            "j_off": self.j_off,
            "parameters": self.refined(),
        }


class Prover:
    """The trials of one run (module docstring): ``basis`` of the validation move on this
    path, the ``loop`` model, the identified ``outcome``, the drive's ``units``, at most
    ``refine`` refinement iterations (None: up to :data:`MAX_REFINE`, each only if the
    correction predicts it pays), and ``refit`` (the loop model fitted again with refined
    parameters: a loop fitted with a biased model is biased too)."""

    def __init__(
        self,
        basis: FeedforwardBasis,
        loop: LoopModel,
        outcome: Outcome,
        units: DriveUnits,
        refine: int | None = None,
        refit: Callable[[Params], LoopModel] | None = None,
    ) -> None:
        self.basis, self.loop, self.units, self.refit = basis, loop, units, refit
        self.auto = refine is None
        self.limit = MAX_REFINE if refine is None else refine
        self.ident = outcome.ident
        self.covers = tuple(c for c in outcome.checks if not c.passed)  # on proof (Outcome)
        self.prove_j = bool(self.covers) or any(
            c.name == "capture_vs_loop" and slower_than_loop(c.value) for c in outcome.checks
        )
        self.trials: list[Trial] = []
        self.stopped = "not refined"

    @staticmethod
    def _window(changed: NDArray[np.bool_]) -> int:
        """The first sample the tracking error counts from: one before the first at which
        ``changed`` is non-zero (as :func:`tracking_of`)."""
        moving = np.flatnonzero(changed)
        return max(int(moving[0]) - 1, 0) if moving.size else 0

    def predicted_peak_counts(self, params: Params) -> float:
        """The peak error [counts] ``params`` should leave: timing residual plus floor."""
        e = predict_error(self.basis, params, self.loop.response)
        start = self._window(self.basis.moving())
        peak = float(np.max(np.abs(e[start:]))) if e.size > start else 0.0
        return (peak + self.loop.floor_peak_rad) * self.units.counts_per_rad

    def reach_rad(self, params: Sequence[float]) -> float:
        """The peak error [rad] a trial of ``params`` (J, B, Mf, Ma) may reach and still pass
        the proof (:meth:`verdict`): the predicted peak over :data:`MIN_SHARE`."""
        peak = self.predicted_peak_counts(cast(Params, tuple(params)))
        return peak / MIN_SHARE / self.units.counts_per_rad

    def add(self, rec: Recording, params: Params, gains: dict[str, float | int]) -> Trial:
        """Assess one validation with feedforward (``rec``, drive units) and keep it."""
        err = rec.channels["position_demand"] - rec.channels["position_actual"]
        self.basis = self.basis.at(rec.fs_hz, rec.start + err.size)
        # as the drive held the setpoints, without a held lead-in
        basis = self.basis.latched(rec.setpoint).after(rec.start)
        e_rad = self.units.position_rad(err)
        corr = None
        rows = linear_rows(
            self.units.position_rad(rec.channels["position_actual"]),
            basis.moving(),
            max(1, int(round(GUARD_S * basis.fs_hz))),
        )
        ok = undisturbed(rec.valid, rec.fs_hz)
        if ok is not None:
            rows = rows & ok
        if math.isclose(self.loop.response.fs_hz, rec.fs_hz, rel_tol=1e-9):
            corr = correction(e_rad, basis, params, self.loop.response, rows)
        peak, rms = tracking_of(rec)
        rest = self.predicted_peak_counts(params)
        pred, left, cpr = rest, math.nan, self.units.counts_per_rad
        if corr is not None:  # with the loop's state at the starts this move had, and noise
            pred = max(rest, (corr.peak_expected_rad + corr.peak_unexplained_rad) * cpr)
            left = corr.peak_gains_rad * cpr
        glitched = ok is not None and bool(np.any(~ok & basis.moving()))
        trial = Trial(params, dict(gains), peak, rms, pred, corr, rest, left, glitched)
        self.trials.append(trial)
        return trial

    def best(self) -> int:
        """Index of the trial whose gains left the smallest peak error
        (:attr:`Trial.comparable_counts`); of those within :data:`MIN_IMPROVEMENT` of it, the
        latest (its parameters have the most of the tracking error's evidence behind them).
        Where J must be proven, only among the trials that prove it, if any does."""
        peaks = np.array([t.comparable_counts for t in self.trials])
        if self.prove_j:
            proven = np.array([_j_off(t) <= PROVEN_J_SHARE for t in self.trials])
            peaks = np.where(proven, peaks, np.inf) if proven.any() else peaks
        near = np.flatnonzero(peaks <= np.min(peaks) * (1.0 + MIN_IMPROVEMENT))
        return int(near[-1])

    def next_params(self) -> Params | None:
        """The parameters of the next trial, or None (``stopped`` says why)."""
        last = self.trials[-1]
        if len(self.trials) >= 2:
            before = min(t.comparable_counts for t in self.trials[:-1])
            gain = 1.0 - last.comparable_counts / before if before > 0 else 0.0
            if gain < MIN_IMPROVEMENT:
                self.stopped = f"the last iteration improved the peak by {100 * gain:.3g} %"
                return None
        if len(self.trials) > self.limit:
            how = "the most" if self.auto else f"--refine {self.limit}"
            self.stopped = f"{self.limit} iteration(s) done ({how})"
            return None
        return self._step(last)

    def _step(self, last: Trial) -> Params | None:
        c = last.correction
        if c is None:
            self.stopped = "the validation is recorded at another rate than the loop response"
            return None
        if not c.significant(Z_REFINE):
            self.stopped = "no correction beyond 4 standard errors"
            return None
        step = c.step()
        reach = max(
            (abs(d) / abs(p) for d, p in zip(step, last.params, strict=True) if p), default=0.0
        )
        if reach > MAX_STEP:  # the correction's direction, as far as a trial may go
            step = cast(Params, tuple(d * MAX_STEP / reach for d in step))
        gain = c.expected_gain
        physical = abs(step[0]) >= MIN_J_STEP * abs(last.params[0])  # J itself is off
        if self.auto and gain < MIN_IMPROVEMENT and not physical:
            self.stopped = f"the correction would cut the peak error by {100 * gain:.3g} %"
            return None
        new: Params = tuple(p + d for p, d in zip(last.params, step, strict=True))  # type: ignore[assignment]
        if self.refit is not None:
            with contextlib.suppress(IdentificationError):  # else the last loop model stays
                self.loop = self.refit(new)
        return new

    def verdict(self, peak_before_counts: float) -> Proof:
        """The proof of the best trial (see :class:`Proof`); ``passed`` False when it cut the
        peak error less than :data:`MIN_SHARE` of the predicted ratio."""
        k = self.best()
        t = self.trials[k]
        peak, expected = t.judged
        j_off = _j_off(t) if self.prove_j else None
        pred = peak_before_counts / expected if expected else math.inf
        meas = peak_before_counts / peak if peak > 0 else math.inf
        share = meas / pred if math.isfinite(pred) and pred > 0 else 1.0
        return Proof(
            tuple(self.trials),
            k,
            peak_before_counts,
            pred,
            meas,
            share,
            bool(
                peak < peak_before_counts
                and share >= MIN_SHARE
                and (j_off is None or j_off <= PROVEN_J_SHARE)
            ),
            self.limit,
            self.stopped,
            tuple(e.value for e in self.ident.estimates),  # type: ignore[arg-type]
            tuple(e.stderr for e in self.ident.estimates),  # type: ignore[arg-type]
            self.loop.response.sim_r2,
            self.covers,
            j_off,
        )


def _j_off(t: Trial) -> float:
    """How far [share of J] the trial's tracking error puts J at least (95 %) from what its
    gains used: the correction less its interval, 0 where that covers it (inf: not
    estimated)."""
    c = t.correction
    if c is None or not c.fitted[0] or not t.params[0] or not math.isfinite(c.stderr[0]):
        return math.inf
    return max(abs(c.delta[0]) - Z95 * c.stderr[0], 0.0) / abs(t.params[0])
