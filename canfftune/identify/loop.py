"""The position loop's response from disturbance torque to tracking error, fitted from data.

No knowledge of the drive's PID is needed: a run without feedforward is a record of the torque
the axis needed (the identified model evaluated on the demanded trajectory, N·m) and of the
tracking error it caused (demand - actual, rad). A low-order discrete model between the two,

    e[n] = -a1*e[n-1] - ... - a_na*e[n-na] + b0*tau[n-d] + ... + b_(nb-1)*tau[n-d-nb+1]

is fitted by least squares (equation error), for every dead time ``d`` up to a bound, and the
one whose *simulation* (driven by the torque alone, with the loop's free response where its
state is not known: after a glitch left out, and from the start of a recording that does not
begin at rest) matches the error best is kept: it must be
stable, since it is used to predict the error other torques leave (e.g. the part of the torque
the feedforward does not cancel) and to pass the feedforward's basis signals through the loop
when the gains are refined from a measured error.

Pure numpy/scipy on SI arrays sampled at one rate; no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from ..errors import IdentificationError
from .signals import FloatArray, runs

#: default model orders (poles, zeros), largest dead time tried [samples], Steiglitz-McBride
#: iterations
NA, NB, MAX_DELAY, ITERATIONS = 3, 4, 2, 25
#: Steiglitz-McBride stops once no pole coefficient moves by more than this
CONVERGED = 1e-5
#: a response whose simulation explains less than this of the error's variance is refused
MIN_SIM_R2 = 0.95


@dataclass(frozen=True)
class LoopResponse:
    """Discrete model ``E(z)/T(z) = z^-d B(z)/A(z)`` from torque [N·m] to tracking error
    [rad] at ``fs_hz`` [Hz]. ``sim_r2`` is the share of the error's variance its simulation
    explains on the data it was fitted to, ``rms_rad`` the simulation's residual RMS [rad]."""

    b: tuple[float, ...]
    a: tuple[float, ...]
    delay: int
    fs_hz: float
    sim_r2: float
    rms_rad: float

    def apply(self, torque_nm: FloatArray) -> FloatArray:
        """The tracking error [rad] the loop answers ``torque_nm`` [N·m] with (from rest)."""
        x = np.asarray(torque_nm, dtype=np.float64)
        if self.delay:
            x = np.concatenate([np.zeros(self.delay), x[: x.size - self.delay]])
        return np.asarray(signal.lfilter(self.b, self.a, x), dtype=np.float64)

    def dc_gain_rad_per_nm(self) -> float:
        """Steady-state error per N·m of constant torque [rad/N·m] (0 with integral action)."""
        return float(sum(self.b) / sum(self.a))


def still_samples(position_rad: FloatArray) -> NDArray[np.bool_]:
    """Samples at which the axis stood still: the position did not change since the sample
    before (held by static friction, or stopped)."""
    x = np.asarray(position_rad, dtype=np.float64)
    return np.concatenate([[True], np.diff(x) == 0.0]) if x.size else np.zeros(0, dtype=bool)


def needed_torque(
    params: tuple[float, float, float, float],
    acc_rad_s2: FloatArray,
    vel_rad_s: FloatArray,
    position_rad: FloatArray,
    motor_torque_nm: FloatArray | None = None,
) -> FloatArray:
    """The torque [N·m] the axis needed to follow the demand (acceleration [rad/s²], velocity
    [rad/s]) with ``params`` = (J [kg·m²], B [N·m·s/rad], Mf [N·m], Ma [N·m]): the input the
    loop answers with its tracking error. The friction is the Coulomb friction of the *actual*
    motion (the sign of the actual position's change, ``position_rad``); where the axis stood
    still, static friction held it and took whatever the motor applied, so with the motor
    torque [N·m] (Kt times the torque-producing current) the friction there is that torque
    less the constant one: the loop stays linear in this input through standstills."""
    j, b, mf, ma = params
    x = np.asarray(position_rad, dtype=np.float64)
    step = np.gradient(x) if x.size > 1 else np.zeros_like(x)
    friction = mf * np.sign(step)
    if motor_torque_nm is not None:
        still = still_samples(x)
        friction = np.where(still, np.asarray(motor_torque_nm, dtype=np.float64) - ma, friction)
    return np.asarray(j * acc_rad_s2 + b * vel_rad_s + friction + ma, dtype=np.float64)


#: a run of samples shorter than this between glitches is left out: too short to tell the loop's
#: free state there from what the fit is after
MIN_RUN = 24


def long_runs(rows: NDArray[np.bool_], min_len: int = MIN_RUN) -> NDArray[np.bool_]:
    """``rows`` without its runs of True shorter than ``min_len`` samples."""
    r = np.asarray(rows, dtype=bool).copy()
    for run in runs(r):
        if run.stop - run.start < min_len:
            r[run] = False
    return r


def restart_columns(
    rows: NDArray[np.bool_], a: FloatArray, after_gaps: bool = False
) -> list[FloatArray]:
    """Free responses of ``1/A(z)`` (one per lag up to the order) from the first sample of each
    run of True in ``rows``, each zero past its run's end (the next run has its own): the
    loop's unknown state there, after a standstill or a glitch left out. ``after_gaps``: only
    for runs after a False (a run from sample 0 starts where the state is known)."""
    r = np.asarray(rows, dtype=bool)
    order, n = len(a) - 1, r.size
    if order < 1 or n == 0:
        return []
    imp = np.zeros(n)
    imp[0] = 1.0
    h = np.asarray(signal.lfilter([1.0], a, imp), dtype=np.float64)
    cols: list[FloatArray] = []
    for run in runs(r):
        if after_gaps and run.start == 0:
            continue
        for k in range(run.start, min(run.start + order, run.stop)):
            col = np.zeros(n)
            col[k : run.stop] = h[: run.stop - k]
            cols.append(col)
    return cols


#: a recording starts at rest while the error at its first sample is at most this share of its
#: peak: a CSP run starts a few counts off its demand after the enable's confirmation (0-0.4 %
#: of the peak, a state its fit from rest absorbs: fitted free, its predictions at 1250 Hz came
#: out 2-3 times too good and 4 of 10 runs were refused), a vertical axis that sagged while a
#: shared bus delayed its start 17 %
REST_SHARE = 0.02


def starts_at_rest(error_rad: FloatArray) -> bool:
    """Whether a recording of the tracking error [rad] starts where its loop was enabled, at
    rest: the error at its first sample at most :data:`REST_SHARE` of its peak (a drive takes
    its actual position as its demand when enabled). Else the loop was well into a transient
    there (a vertical axis sagged while a shared bus delayed the start), in a state not known
    either."""
    e = np.abs(np.asarray(error_rad, dtype=np.float64))
    return e.size == 0 or float(e[0]) <= REST_SHARE * float(np.max(e))


def _with_restarts(
    x: FloatArray, rows: NDArray[np.bool_], a: FloatArray, start: int, at_rest: bool
) -> FloatArray:
    """``x`` (its rows from sample ``start`` on) with the restart columns after each gap in
    ``rows`` beside it, and from the first sample unless the recording starts ``at_rest``."""
    cols = restart_columns(rows, a, after_gaps=at_rest)
    if not cols:
        return x
    return np.column_stack([x, np.column_stack(cols)[start:]])


def loop_residual(
    resp: LoopResponse, torque_nm: FloatArray, error_rad: FloatArray, rows: NDArray[np.bool_]
) -> FloatArray:
    """``error_rad`` less the loop's answer to ``torque_nm`` and less the loop's free response
    after each gap in ``rows`` (a glitch left out: the state after it is not the torque's
    doing), and from the first sample where the recording does not start at rest
    (:func:`starts_at_rest`), fitted on ``rows`` [rad]."""
    r = np.asarray(error_rad, dtype=np.float64) - resp.apply(torque_nm)
    cols = restart_columns(rows, np.asarray(resp.a), after_gaps=starts_at_rest(error_rad))
    if cols:
        f = np.column_stack(cols)
        c, *_ = np.linalg.lstsq(f[rows], r[rows], rcond=None)
        r = r - f @ c
    return r


def _lagged(x: FloatArray, start: int, lags: range) -> FloatArray:
    n = x.size
    return np.column_stack([x[start - k : n - k] for k in lags])


def _stable(a: FloatArray) -> FloatArray:
    """``a`` with every root outside the unit circle reflected inside (same magnitude
    response up to a constant, a stable simulation)."""
    roots = np.roots(a)
    big = np.abs(roots) >= 1.0
    if not big.any():
        return a
    roots[big] = 1.0 / np.conj(roots[big])
    return np.real(np.poly(roots))


def _fit_b(
    a: FloatArray, u: FloatArray, y: FloatArray, nb: int, d: int, rows: NDArray[np.bool_]
) -> FloatArray:
    """Output-error numerator for fixed poles: y = z^-d B(z)/A(z) u is linear in B (fitted on
    the ``rows`` kept)."""
    uf = signal.lfilter([1.0], a, u)
    start = d + nb - 1
    x = _with_restarts(_lagged(uf, start, range(d, d + nb)), rows, a, start, starts_at_rest(y))
    keep = rows[start:]
    b, *_ = np.linalg.lstsq(x[keep], y[start:][keep], rcond=None)
    return np.asarray(b[:nb], dtype=np.float64)


def _steiglitz_mcbride(
    u: FloatArray,
    y: FloatArray,
    na: int,
    nb: int,
    d: int,
    iterations: int,
    rows: NDArray[np.bool_],
) -> tuple[FloatArray, FloatArray]:
    """Poles and zeros by Steiglitz-McBride (equation error on data prefiltered by the last
    1/A, which converges to the output-error fit) on the ``rows`` kept, poles kept stable."""
    a = np.array([1.0])
    start = max(na, d + nb - 1)
    keep = rows[start:]
    at_rest = starts_at_rest(y)
    for _ in range(iterations):
        uf, yf = signal.lfilter([1.0], a, u), signal.lfilter([1.0], a, y)
        x = np.column_stack(
            [-_lagged(yf, start, range(1, na + 1)), _lagged(uf, start, range(d, d + nb))]
        )
        x = _with_restarts(x, rows, a, start, at_rest)
        theta, *_ = np.linalg.lstsq(x[keep], yf[start:][keep], rcond=None)
        a_new = _stable(np.concatenate([[1.0], theta[:na]]))
        done = a_new.size == a.size and float(np.max(np.abs(a_new - a))) < CONVERGED
        a = a_new
        if done:
            break
    return a, _fit_b(a, u, y, nb, d, rows)


def fit_loop_response(
    torque_nm: FloatArray,
    error_rad: FloatArray,
    fs_hz: float,
    na: int = NA,
    nb: int = NB,
    max_delay: int = MAX_DELAY,
    iterations: int = ITERATIONS,
    rows: NDArray[np.bool_] | None = None,
) -> LoopResponse:
    """Fit the response from ``torque_nm`` [N·m] to ``error_rad`` [rad], both sampled at
    ``fs_hz`` [Hz] from the instant the loop was enabled (at rest, zero error). The torque is
    what the axis needed (use the sign of the *actual* velocity for the friction: the loop is
    linear in that input). ``rows`` (None: all) are the samples fitted and scored: leave out
    those a capture glitch disturbed (the loop's answer to a late setpoint is not the torque's
    doing). Raises IdentificationError when no stable model explains the error."""
    tau = np.asarray(torque_nm, dtype=np.float64)
    e = np.asarray(error_rad, dtype=np.float64)
    if tau.shape != e.shape or tau.ndim != 1 or tau.size < 20 * (na + nb + max_delay):
        raise IdentificationError(
            f"the loop response needs torque and error of one length (>= "
            f"{20 * (na + nb + max_delay)} samples), got {tau.size} and {e.size}"
        )
    if not (np.all(np.isfinite(tau)) and np.all(np.isfinite(e))):
        raise IdentificationError("torque or tracking error has NaN/inf samples")
    keep = np.ones(e.size, dtype=bool) if rows is None else long_runs(rows)
    if keep.shape != e.shape or int(keep.sum()) < 20 * (na + nb + max_delay):
        raise IdentificationError(
            f"the loop response needs {20 * (na + nb + max_delay)} undisturbed samples, "
            f"{int(keep.sum())} of {e.size} are"
        )
    energy = float(e[keep] @ e[keep])
    if energy == 0.0 or float(np.ptp(tau)) == 0.0:
        raise IdentificationError("the run without feedforward shows no tracking error to fit")
    t_scale, e_scale = float(np.max(np.abs(tau))), float(np.sqrt(energy / keep.sum()))
    tn, en = tau / t_scale, e / e_scale
    best: LoopResponse | None = None
    for d in range(max_delay + 1):
        a, bn = _steiglitz_mcbride(tn, en, na, nb, d, iterations, keep)
        b = bn * e_scale / t_scale
        cand = LoopResponse(
            tuple(float(v) for v in b), tuple(float(v) for v in a), d, float(fs_hz), 0.0, 0.0
        )
        resid = loop_residual(cand, tau, e, keep)[keep]
        r2 = 1.0 - float(resid @ resid) / energy
        cand = LoopResponse(cand.b, cand.a, d, float(fs_hz), r2, float(np.sqrt(np.mean(resid**2))))
        if best is None or cand.sim_r2 > best.sim_r2:
            best = cand
    if best is None or best.sim_r2 < MIN_SIM_R2:
        raise IdentificationError(
            f"the tracking error of the run without feedforward is not explained by the torque "
            f"the identified model needs (R² {best.sim_r2 if best else 0.0:.3f}, need "
            f"{MIN_SIM_R2}): the "
            "identification or the recording is wrong"
        )
    return best
