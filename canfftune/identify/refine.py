"""Predict the tracking error a set of feedforward parameters leaves, and refine the parameters
from the error a validation move with them left.

Iterative feedforward tuning. With ``G`` the loop's response from torque to tracking error
(:class:`~canfftune.identify.loop.LoopResponse`), the error of a move with feedforward is the
loop's answer to the torque the feedforward did not supply::

    e = G(nominal @ p_true - applied @ p)

``nominal`` holds the four basis signals of the motion the drive's position loop follows
(acceleration [rad/s²], velocity [rad/s], sign of velocity, constant 1: the torque the axis needs
per unit of J, B, Mf, Ma) and ``applied`` the same four as the drive's feedforward puts them on
the axis (evaluated ahead by its lead, held over a cycle, through the current loop):
:class:`FeedforwardBasis`, which the motion path computes for its own timing. So the
timing the tool knows is modelled, not folded into the parameters:

- the error the parameters ``p`` should leave is ``G((nominal - applied) @ p)`` (the timing
  residual, :func:`predict_error`);
- subtracting it from a measured error leaves ``G(nominal @ (p_true - p))``: the correction is
  the least-squares regression of that on the basis signals through ``G``
  (:func:`correction`).

A drive may follow a motion beside the demand its error is sampled at: one that interpolates
linearly between setpoints follows its chords' mean, ``a * T**2 / 12`` off the setpoints (CSP,
:func:`~canfftune.motion.csp.basis.chord_offset`). The error then carries minus that offset
whatever the gains (:attr:`FeedforwardBasis.demand_offset_rad`, part of the prediction);
left in the regressed error it is folded into J (+0.6..+0.9 % at 250 Hz).

A path may know its feedforward's timing to a cycle but not within it (CSP: the drive's loop
ticks inside the SYNC period, the current loop modelled at the SYNC rate): its basis says
``free_timing`` and the regression estimates how much earlier the feedforward acts than the
basis says, with one more regressor (the loop's answer to the rate of change of the
feedforward torque). Left out, a few tenths of a cycle show as a per-cent bias of J.

Where the axis stands still, static friction holds it with whatever torque it gets: the loop is
not linear there. Those samples are left out, and the loop's unknown state when the axis moves
again gets free-response regressors of its own. A Coulomb-friction or constant-torque error is
a torque step at a start, whose answer is a free response too: the tracking error refines J and
B, and reports Mf and Ma as not fitted (:data:`REFINABLE`). The loop colours the noise: the
regression is prewhitened by an autoregressive filter fitted to its own residual (generalised
least squares), and the standard errors come from batch means of the whitened scores. Pure
numpy/scipy on SI arrays; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import linalg, ndimage, signal

from ..errors import IdentificationError
from .loop import MIN_RUN, LoopResponse, long_runs, restart_columns, still_samples
from .signals import FloatArray

#: the four parameters, in the order of the basis signals
NAMES = ("J_kgm2", "B_nms_per_rad", "Mf_nm", "Ma_nm")
#: the parameters a tracking error can correct: J and B (Coulomb friction and the constant show
#: only as steps at the starts, which the loop's unknown state after a standstill absorbs)
REFINABLE = (True, True, False, False)
#: two-sided 95 % quantile (large sample)
Z95 = 1.959963984540054
#: order of the autoregressive filter that whitens the regression's residual
AR_ORDER = 8

Params = tuple[float, float, float, float]


@dataclass(frozen=True)
class FeedforwardBasis:
    """The feedforward's four basis signals along one move, sampled like its recording at
    ``fs_hz`` [Hz], columns acceleration [rad/s²], velocity [rad/s], sign of velocity,
    constant: ``nominal`` of the motion the drive's position loop follows, ``applied`` as the
    drive's feedforward puts them on the axis (so ``applied @ p`` is the feedforward torque
    [N·m] of the parameters ``p``)."""

    nominal: FloatArray
    applied: FloatArray
    fs_hz: float
    #: the path knows the feedforward's timing to a cycle but not within it (the drive's own
    #: loop ticks inside the period): :func:`correction` estimates it from the measured error
    free_timing: bool = False
    #: how far [rad] the motion the position loop follows lies ahead of the demand at which the
    #: tracking error is sampled (None: nowhere): the error carries minus this whatever the
    #: feedforward (a drive interpolating linearly between setpoints follows its segments'
    #: mean, :func:`~canfftune.motion.csp.basis.chord_offset`)
    demand_offset_rad: FloatArray | None = None

    def __post_init__(self) -> None:
        n = np.shape(self.nominal)
        if len(n) != 2 or n[1] != 4 or np.shape(self.applied) != n:
            raise IdentificationError(
                f"a feedforward basis is two n x 4 arrays, got {np.shape(self.nominal)} and "
                f"{np.shape(self.applied)}"
            )
        if self.demand_offset_rad is not None and np.shape(self.demand_offset_rad) != n[:1]:
            raise IdentificationError(
                f"a feedforward basis' demand offset has {np.size(self.demand_offset_rad)} "
                f"samples, its rows {n[0]}"
            )

    def _rows(
        self, nominal: FloatArray, applied: FloatArray, index: slice | NDArray[np.int64]
    ) -> FeedforwardBasis:
        """This basis with other rows, its demand offset taken at ``index``."""
        m = self.demand_offset_rad
        return FeedforwardBasis(
            nominal, applied, self.fs_hz, self.free_timing, None if m is None else m[index]
        )

    def offset_rad(self) -> FloatArray:
        """:attr:`demand_offset_rad` at every sample (zeros where there is none) [rad]."""
        if self.demand_offset_rad is None:
            return np.zeros(self.nominal.shape[0])
        return np.asarray(self.demand_offset_rad, dtype=np.float64)

    def after(self, start: int) -> FeedforwardBasis:
        """The basis from sample ``start`` on (a recording that begins there)."""
        if start == 0:
            return self
        return self._rows(self.nominal[start:], self.applied[start:], slice(start, None))

    def at(self, fs_hz: float, n: int) -> FeedforwardBasis:
        """The basis at ``n`` samples ``1/fs_hz`` [Hz] apart from the same start (linear
        interpolation, the sign columns signs again; itself if it is sampled so already): for a
        recording at another rate than the move was planned."""
        if n == self.nominal.shape[0] and math.isclose(fs_hz, self.fs_hz, rel_tol=1e-9):
            return self
        t = np.arange(n, dtype=np.float64) / fs_hz
        ts = np.arange(self.nominal.shape[0], dtype=np.float64) / self.fs_hz

        def resample(x: FloatArray) -> FloatArray:
            out = np.column_stack([np.interp(t, ts, c) for c in x.T])
            out[:, 2] = np.sign(out[:, 2])
            return out

        m = self.demand_offset_rad
        return FeedforwardBasis(
            resample(self.nominal),
            resample(self.applied),
            fs_hz,
            self.free_timing,
            None if m is None else np.interp(t, ts, m),
        )

    def latched(self, setpoint: NDArray[np.int64] | None) -> FeedforwardBasis:
        """The basis of a run whose drive held setpoint ``setpoint[k]`` (a row of this basis;
        -1: none yet) at sample ``k`` (:attr:`~canfftune.drive.recording.Recording.setpoint`),
        ``k`` counting the rows the run has. Where a setpoint came late the drive held the last
        one a cycle and the move goes on a cycle later: the rows are taken at the held setpoint
        (``applied`` too: a torque offset travels with its setpoint). The late cycle itself (the
        demand at rest for a cycle, then a double step: the current saturates) is not modelled:
        the samples it disturbs are left out and the loop's state after it is fitted free
        (:func:`~canfftune.identify.loop.restart_columns`). Itself (at ``setpoint``'s length)
        where every sample held its own setpoint."""
        n = self.nominal.shape[0]
        if setpoint is None or n < 1:
            return self
        held = np.clip(np.asarray(setpoint, dtype=np.int64), 0, n - 1)
        if np.array_equal(held, np.minimum(np.arange(held.size), n - 1)):
            return self.at(self.fs_hz, held.size)
        return self._rows(self.nominal[held], self.applied[held], held)

    def retimed(self, shift_s: float) -> FeedforwardBasis:
        """The basis with the feedforward acting ``shift_s`` [s] earlier than this one says
        (``applied`` evaluated that much later; held at the ends)."""
        if shift_s == 0.0:
            return self
        k = np.arange(self.applied.shape[0], dtype=np.float64)
        ahead = k + shift_s * self.fs_hz
        applied = np.column_stack([np.interp(ahead, k, c) for c in self.applied.T])
        return self._rows(self.nominal, applied, slice(None))

    def timing_rate_nm_per_s(self, params: Params) -> FloatArray:
        """How fast [N·m/s] the feedforward torque of ``params`` changes while the demand
        moves: the torque it adds per second by which it acts earlier (:meth:`retimed`)."""
        torque = self.applied @ np.asarray(params, dtype=np.float64)
        rate = np.gradient(torque) * self.fs_hz if torque.size > 1 else np.zeros_like(torque)
        return np.asarray(rate * self.moving(), dtype=np.float64)

    def moving(self) -> NDArray[np.bool_]:
        """Samples at which the demand moves."""
        return np.asarray(self.nominal[:, 1] != 0.0)

    def timing_residual_nm(self, params: Params) -> FloatArray:
        """The torque [N·m] the feedforward of ``params`` misses by its timing alone, while the
        demand moves (0 at standstill, where static friction takes it)."""
        p = np.asarray(params, dtype=np.float64)
        return np.asarray((self.nominal - self.applied) @ p * self.moving(), dtype=np.float64)


def predict_error(basis: FeedforwardBasis, params: Params, response: LoopResponse) -> FloatArray:
    """The tracking error [rad] the feedforward of ``params`` should leave along the move: the
    loop's answer to its timing residual (:meth:`FeedforwardBasis.timing_residual_nm`), less
    the demand offset (:attr:`FeedforwardBasis.demand_offset_rad`)."""
    return response.apply(basis.timing_residual_nm(params)) - basis.offset_rad()


@dataclass(frozen=True)
class Correction:
    """The correction to add to J [kg·m²], B [N·m·s/rad], Mf [N·m], Ma [N·m], with standard
    errors (SI); ``fitted`` says which were estimated (the constant never is, and a basis the
    move does not excite is left at 0). ``r2`` is the share of the regressed error's variance
    explained, ``rms_left_rad`` the RMS of what the regression leaves on the rows used (noise,
    what the model misses), ``peak_error_rad`` the peak of the measured error and
    ``peak_after_rad`` that of the measured error less the part :meth:`step` removes (same
    rows), ``peak_left_rad`` the peak error [rad] the
    parameters corrected by :meth:`step` should leave over the whole move; ``restarts``
    counts the starts from standstill that got free-response regressors.

    ``timing_s`` is how much earlier [s] than the basis says the feedforward acts, with its
    standard error (NaN: not estimated, the path knows it). On the rows used,
    ``peak_unexplained_rad`` is the peak of what neither the timing, the parameters nor the
    loop's restarts explain (noise, a host's glitch), ``peak_expected_rad`` the peak the
    parameters used should leave given the loop's state at this move's starts (the timing
    residual plus the fitted free responses: the state a standstill and the enabling leave,
    which no gain changes), ``peak_gains_rad`` the peak of the measured error less those
    free responses (what the gains left: comparable between moves whose starts differ) and
    ``peak_gains_after_rad`` that less the part :meth:`step` removes."""

    delta: Params
    stderr: Params
    fitted: tuple[bool, bool, bool, bool]
    r2: float
    rms_left_rad: float
    peak_left_rad: float
    restarts: int
    peak_error_rad: float = math.nan
    peak_after_rad: float = math.nan
    timing_s: float = math.nan
    timing_stderr_s: float = math.nan
    peak_unexplained_rad: float = math.nan
    peak_expected_rad: float = math.nan
    peak_gains_rad: float = math.nan
    peak_gains_after_rad: float = math.nan

    @property
    def expected_gain(self) -> float:
        """The share by which :meth:`step` should cut the peak error while the axis moves
        (conservative: this trial's noise counts as staying): of the measured error, or of
        the error the gains left (``peak_gains_rad``), whichever it cuts more. The measured
        peak may be the loop's ringing after the move's start (the host's enable timing),
        which no gain changes; the gains' own peak leaves out what a parameter error did
        through the loop's state at the starts."""

        def cut(before: float, after: float) -> float:
            return 1.0 - after / before if before > 0 else 0.0

        return max(
            cut(self.peak_error_rad, self.peak_after_rad),
            cut(self.peak_gains_rad, self.peak_gains_after_rad),
        )

    def as_dict(self) -> dict[str, dict[str, float | bool]]:
        """Per parameter: the correction, its standard error (SI) and whether it was fitted."""
        return {
            n: {"delta": d, "stderr": s, "fitted": f}
            for n, d, s, f in zip(NAMES, self.delta, self.stderr, self.fitted, strict=True)
        }

    def significant(self, z: float = 4.0) -> bool:
        """Any fitted correction larger than ``z`` standard errors."""
        return any(
            f and abs(d) > z * s
            for d, s, f in zip(self.delta, self.stderr, self.fitted, strict=True)
        )

    def timing_step_s(self, z: float = Z95) -> float:
        """The feedforward's timing correction [s] to model from now on: ``timing_s`` when it is
        beyond ``z`` standard errors, else 0."""
        if abs(self.timing_s) > z * self.timing_stderr_s:  # False for NaN
            return self.timing_s
        return 0.0

    def step(self, z: float = Z95) -> Params:
        """The correction to apply: each fitted component beyond ``z`` standard errors (the
        others stay where they are rather than move by noise)."""
        return tuple(  # type: ignore[return-value]
            d if f and abs(d) > z * s else 0.0
            for d, s, f in zip(self.delta, self.stderr, self.fitted, strict=True)
        )


def moving_rows(
    position_rad: FloatArray, demand_moving: NDArray[np.bool_], guard: int
) -> NDArray[np.bool_]:
    """The samples the loop is linear on: the demand moves and the actual position
    (``position_rad``) changed, with ``guard`` samples either side of every standstill left
    out too."""
    still = still_samples(position_rad) | ~np.asarray(demand_moving, dtype=bool)
    if guard > 0:
        still = ndimage.maximum_filter1d(
            still.astype(np.uint8), size=2 * guard + 1, mode="nearest"
        ).astype(bool)
    return np.asarray(~still)


def _batch_stderr(x: FloatArray, resid: FloatArray, r_inv: FloatArray, block: int) -> FloatArray:
    g = x * resid[:, None]
    n, p = g.shape
    nb = n // block
    if nb >= 8:
        sums = g[: nb * block].reshape(nb, block, p).sum(axis=1)
        omega = sums.T @ sums * (n / (nb * block))
    else:
        omega = g.T @ g * block
    inv = r_inv @ r_inv.T
    return np.sqrt(np.maximum(np.diag(inv @ omega @ inv), 0.0))


def _check(error: FloatArray, basis: FeedforwardBasis, rows: NDArray[np.bool_]) -> None:
    if basis.nominal.shape[0] != error.size or rows.shape != error.shape:
        raise IdentificationError(
            f"the error has {error.size} samples, the basis {basis.nominal.shape[0]} and the "
            f"row mask {rows.size}: they must describe the same move"
        )
    if not (np.all(np.isfinite(error)) and np.all(np.isfinite(basis.nominal))):
        raise IdentificationError("tracking error or basis has NaN/inf samples")
    if int(rows.sum()) < 100:
        raise IdentificationError(
            f"only {int(rows.sum())} samples of the move are in motion: too few to refine from"
        )


def _prewhiten(
    y: FloatArray, x: FloatArray, rows: NDArray[np.bool_], order: int
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """``y`` and the columns of ``x`` through the AR(``order``) filter that whitens the
    residual of a first least-squares fit on ``rows`` (generalised least squares: the loop
    colours the noise, and ordinary least squares would trust it too much), with the rows
    whose filter reaches an excluded row left out."""
    th, *_ = np.linalg.lstsq(x[rows], y[rows], rcond=None)
    res = np.where(rows, y - x @ th, 0.0)
    ok = rows.copy()
    for k in range(1, order + 1):
        ok &= np.concatenate([np.zeros(k, dtype=bool), rows[:-k]])
    lagged = np.column_stack([np.concatenate([np.zeros(k), res[:-k]]) for k in range(1, order + 1)])
    ar, *_ = np.linalg.lstsq(lagged[ok], res[ok], rcond=None)
    filt = np.concatenate([[1.0], -ar])
    yw = np.asarray(signal.lfilter(filt, [1.0], y), dtype=np.float64)
    xw = np.asarray(signal.lfilter(filt, [1.0], x, axis=0), dtype=np.float64)
    return yw, xw, ok


def _solve(
    y: FloatArray, x: FloatArray, rows: NDArray[np.bool_], block: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Least squares (QR on scaled columns) over ``rows``: solution, batch-means standard
    errors and residual. A column that is zero on every row (a restart whose response starts
    past the last row kept) is left out: its coefficient is 0, its error NaN."""
    scale = np.sqrt(np.mean(x[rows] ** 2, axis=0))
    live = scale > 0
    xs = x[rows][:, live] / scale[live]
    q, r = linalg.qr(xs, mode="economic")
    theta, se = np.zeros(x.shape[1]), np.full(x.shape[1], math.nan)
    theta[live] = linalg.solve_triangular(r, q.T @ y[rows]) / scale[live]
    resid = y[rows] - x[rows] @ theta
    r_inv = linalg.solve_triangular(r, np.eye(r.shape[0]))
    se[live] = _batch_stderr(xs, resid, r_inv, block) / scale[live]
    return theta, se, resid


def _nuisance(
    basis: FeedforwardBasis, params: Params, response: LoopResponse, rows: NDArray[np.bool_]
) -> tuple[list[FloatArray], list[FloatArray]]:
    """The regressors besides the parameters': the feedforward's timing (a basis with
    ``free_timing``: the loop's answer to the torque it would add by acting 1 s earlier,
    negated as it is supplied) and the restarts' free responses."""
    timing = []
    if basis.free_timing:
        timing.append(-response.apply(basis.timing_rate_nm_per_s(params)))
    return timing, restart_columns(rows, np.asarray(response.a, dtype=np.float64))


def _free_starts(
    left_rad: FloatArray, restart: list[FloatArray], rows: NDArray[np.bool_]
) -> FloatArray:
    """The loop's free responses after the restarts (columns ``restart``) fitted to what the
    timing and the parameters leave [rad] on ``rows``, as measured. The whitened fit that
    estimates the parameters drops each run's first :data:`AR_ORDER` rows and hardly sees a slow
    mode's level: its restart coefficients extrapolate into the start of a short run (1250 Hz,
    a 41-sample run after a glitch: 26 counts left where the free response fits to 1.3)."""
    if not restart:
        return np.zeros_like(left_rad)
    cols = np.column_stack(restart)
    theta, *_ = np.linalg.lstsq(cols[rows], left_rad[rows], rcond=None)
    return np.asarray(cols @ theta, dtype=np.float64)


def correction(
    error_rad: FloatArray,
    basis: FeedforwardBasis,
    params: Params,
    response: LoopResponse,
    rows: NDArray[np.bool_],
    block_s: float = 0.1,
    min_share: float = 1e-3,
) -> Correction:
    """Regress the tracking error [rad] a move with the feedforward of ``params`` left, less
    the error its timing alone should leave, on the basis signals through ``response``
    (module docstring), over ``rows`` (:func:`moving_rows`), prewhitened
    (:data:`AR_ORDER`); with ``basis.free_timing`` the feedforward's timing within the cycle is
    estimated alongside (one regressor: J and B stay physical instead of absorbing it). A
    basis whose filtered signal is below ``min_share`` of the largest one is not fitted.
    Raises IdentificationError for mismatched or non-finite input."""
    e = np.asarray(error_rad, dtype=np.float64)
    rows = long_runs(np.asarray(rows, dtype=bool), max(MIN_RUN, 3 * AR_ORDER))
    _check(e, basis, rows)
    pred = predict_error(basis, params, response)
    y = e - pred
    cols = np.column_stack([response.apply(basis.nominal[:, k]) for k in range(4)])
    size = np.sqrt(np.mean(cols[rows] ** 2, axis=0))
    use = (size > min_share * float(np.max(size))) & np.array(REFINABLE)
    timing, restart = _nuisance(basis, params, response, rows)
    x_all = np.column_stack([cols[:, use], *timing, *restart])
    yw, xw, rows_w = _prewhiten(y, x_all, rows, AR_ORDER)
    theta, se, resid = _solve(yw, xw, rows_w, max(int(round(block_s * response.fs_hz)), 1))
    k = int(use.sum())
    delta, stderr = np.zeros(4), np.full(4, math.nan)
    delta[use], stderr[use] = theta[:k], se[:k]
    step = np.where(use & (np.abs(delta) > Z95 * np.nan_to_num(stderr, nan=np.inf)), delta, 0.0)
    fix = cols @ step
    sst = float(yw[rows_w] @ yw[rows_w])
    left = (y - x_all @ theta)[rows]
    m = k + len(timing)
    starts = _free_starts(y - x_all[:, :m] @ theta[:m], restart, rows)
    return Correction(
        tuple(float(v) for v in delta),  # type: ignore[arg-type]
        tuple(float(v) for v in stderr),  # type: ignore[arg-type]
        tuple(bool(u) for u in use),  # type: ignore[arg-type]
        1.0 - float(resid @ resid) / sst if sst > 0 else 0.0,
        float(np.sqrt(np.mean(left**2))),
        float(np.max(np.abs(e - fix))),
        len(restart) // max(len(response.a) - 1, 1),
        float(np.max(np.abs(e[rows]))),
        float(np.max(np.abs((e - fix)[rows]))),
        float(theta[k]) if timing else math.nan,
        float(se[k]) if timing else math.nan,
        float(np.max(np.abs(left))),
        float(np.max(np.abs((pred + starts)[rows]))),
        float(np.max(np.abs((e - starts)[rows]))),
        float(np.max(np.abs((e - starts - fix)[rows]))),
    )
