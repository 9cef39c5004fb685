"""Identify the current loop (first order, time constant tau [s], dead time [cycles]) from the
recorded current command and measured current. Pure numpy/scipy, SI units, no I/O.

Model (zero-order hold at Fs, as in the paper and the drive): the current measured at the start
of cycle k answers the command of cycle k-1-d through 1/(tau*s + 1):

    i[k] = a*i[k-1] + (1-a)*u[k-1-d],      a = exp(-1/(Fs*tau))

Fitted as an output error (the model is driven by the command only, never by the noisy
measurement, so measurement noise does not bias tau). The interval comes from the curvature of
the residual sum of squares with the residual variance estimated from batch means, since the
residual of a loop that regulates a noisy measurement is not white.

The feedforward lead that cancels the loop's lag is ``tau + d/Fs + 1/(2*Fs)``: the command is
held for a whole cycle, so on average it acts half a cycle late on top of the loop itself.

A loop identified from one recording (the probe move's) serves another that leaves the command
out when it is :func:`precise` enough for that lead; the other recording's trace then states
it in its metadata (:func:`loop_metadata`, :func:`loop_from_metadata`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy import optimize, signal

from ..errors import IdentificationError
from .fit import Z95
from .signals import FloatArray

MAX_DEAD_CYCLES = 4
#: a loop identified to within this many loop cycles (half-width of tau's 95 % interval) is
#: precise enough for the feedforward lead: 0.02 cycle is 8 us at 2500 Hz
PRECISE_LEAD_CYCLES = 0.02
#: the trace metadata that state a current loop identified elsewhere
_META = ("tau_s", "tau_stderr_s", "dead_cycles", "rms_a", "source")


@dataclass(frozen=True)
class CurrentLoop:
    """The identified current loop: time constant [s] with its standard error, dead time
    [cycles], and the residual RMS [A]. ``source`` is "identified" (from the recording it
    serves), "probe" (from the probe move's) or "profile"."""

    tau_s: float
    tau_stderr_s: float
    dead_cycles: int
    rms_a: float
    fs_hz: float
    source: Literal["identified", "profile", "probe"]

    @property
    def tau_ci95_s(self) -> tuple[float, float]:
        """95 % interval of tau [s]."""
        return (self.tau_s - Z95 * self.tau_stderr_s, self.tau_s + Z95 * self.tau_stderr_s)

    @property
    def lead_s(self) -> float:
        """Feedforward lead that cancels the lag [s]: tau + dead time + half a cycle (ZOH)."""
        return self.tau_s + (self.dead_cycles + 0.5) / self.fs_hz


def _response(u: FloatArray, a: float, dead: int, i0: float) -> FloatArray:
    """Model current for commands ``u`` (the loop settled at ``i0`` before the record)."""
    x = np.concatenate([np.full(dead + 1, i0), u[: u.size - dead - 1]])
    zi = signal.lfilter_zi([1.0 - a], [1.0, -a]) * i0
    out, _ = signal.lfilter([1.0 - a], [1.0, -a], x, zi=zi)
    return np.asarray(out, dtype=np.float64)


def from_profile(tau_s: float, fs_hz: float) -> CurrentLoop:
    """The profile's current-loop time constant, when the drive records no measured current."""
    return CurrentLoop(tau_s, math.nan, 0, math.nan, float(fs_hz), "profile")


def identify_current_loop(
    command_a: FloatArray, current_a: FloatArray, fs_hz: float, max_tau_s: float | None = None
) -> CurrentLoop:
    """Fit tau [s] and the dead time [cycles] of the current loop to command and measurement
    [A]. Raises IdentificationError if the command does not excite the loop."""
    u = np.asarray(command_a, dtype=np.float64)
    y = np.asarray(current_a, dtype=np.float64)
    if u.shape != y.shape or u.size < 100:
        raise IdentificationError(
            "current-loop identification needs command and measured "
            f"current of equal length (>= 100 samples), got {u.size}"
        )
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
        raise IdentificationError("current command or measurement has NaN/inf samples")
    du = np.diff(u)
    if float(np.std(du)) == 0.0:
        raise IdentificationError(
            "the current command never changes: nothing to identify the current loop from"
        )
    dt = 1.0 / fs_hz
    hi = max_tau_s if max_tau_s is not None else 50.0 * dt
    lo = 0.02 * dt
    i0 = float(y[0])
    log_tau, dead = _best_fit(u, y, dt, lo, hi, i0)
    tau = math.exp(log_tau)
    if tau >= 0.99 * hi or tau <= 1.01 * lo:
        raise IdentificationError(
            f"current-loop time constant at the search bound ({tau:.3g} s):"
            " check that the recorded command and current belong together"
        )
    resid, se = _tau_stderr(u, y, tau, dead, i0, fs_hz)
    return CurrentLoop(
        tau, se, dead, math.sqrt(float(resid @ resid) / y.size), float(fs_hz), "identified"
    )


def _best_fit(
    u: FloatArray, y: FloatArray, dt: float, lo: float, hi: float, i0: float
) -> tuple[float, int]:
    """log(tau [s]) and the dead time [cycles] with the least squared output error."""

    def rss(log_tau: float, dead: int) -> float:
        a = math.exp(-dt / math.exp(log_tau))
        r = y - _response(u, a, dead, i0)
        return float(r @ r)

    best = (math.inf, math.log(lo), 0)
    for dead in range(MAX_DEAD_CYCLES + 1):
        res = optimize.minimize_scalar(
            rss,
            bounds=(math.log(lo), math.log(hi)),
            args=(dead,),
            method="bounded",
            options={"xatol": 1e-8},
        )
        if dead == 0 or res.fun < best[0]:
            best = (float(res.fun), float(res.x), dead)
    return best[1], best[2]


def _tau_stderr(
    u: FloatArray, y: FloatArray, tau: float, dead: int, i0: float, fs_hz: float
) -> tuple[FloatArray, float]:
    """Residual [A] and standard error of tau [s]: Gauss-Newton on tau with the residual
    variance from batch means (the residual of a regulating loop is not white)."""
    dt = 1.0 / fs_hz
    a = math.exp(-dt / tau)
    resid = y - _response(u, a, dead, i0)
    h = tau * 1e-4
    sens = (
        _response(u, math.exp(-dt / (tau + h)), dead, i0)
        - _response(u, math.exp(-dt / (tau - h)), dead, i0)
    ) / (2 * h)
    g = sens * resid
    block = max(1, int(round(20 * tau * fs_hz)))
    nb = g.size // block
    if nb >= 8:
        sums = g[: nb * block].reshape(nb, block).sum(axis=1)
        omega = float(sums @ sums) * g.size / (nb * block)
    else:
        omega = float(g @ g)
    jtj = float(sens @ sens)
    return resid, math.sqrt(omega) / jtj if jtj > 0 else math.inf


def precise(loop: CurrentLoop) -> bool:
    """Whether ``loop`` was identified to within :data:`PRECISE_LEAD_CYCLES`."""
    half = Z95 * loop.tau_stderr_s * loop.fs_hz
    return loop.source != "profile" and math.isfinite(half) and half <= PRECISE_LEAD_CYCLES


def loop_metadata(loop: CurrentLoop) -> dict[str, str]:
    """``loop`` as trace metadata (``current_loop_tau_s`` [s], ``current_loop_tau_stderr_s``
    [s], ``current_loop_dead_cycles``, ``current_loop_rms_a`` [A], ``current_loop_source``)."""
    return {f"current_loop_{k}": str(getattr(loop, k)) for k in _META}


def loop_from_metadata(meta: Mapping[str, str], fs_hz: float) -> CurrentLoop | None:
    """The current loop a trace's metadata state (:func:`loop_metadata`) at the loop rate
    ``fs_hz`` [Hz]; None if they state none. IdentificationError if they state it wrongly."""
    if "current_loop_tau_s" not in meta:
        return None
    try:
        tau, se, dead, rms = (float(meta[f"current_loop_{k}"]) for k in _META[:4])
        source = meta["current_loop_source"]
    except (KeyError, ValueError) as err:
        raise IdentificationError(
            f"the trace's current_loop_* metadata are incomplete or not numbers ({err})"
        ) from err
    if not (tau >= 0.0 and dead == int(dead) and source in ("identified", "probe")):
        raise IdentificationError(
            f"the trace's current loop (tau {tau!r} s, dead time {dead!r} cycles, source "
            f"{source!r}) is not one the tool identifies"
        )
    return CurrentLoop(tau, se, int(dead), rms, float(fs_hz), "probe")


def ripple_offset_s(loop: CurrentLoop) -> float:
    """How much earlier [s] than its samples the current of a first-order loop driven by a
    held command acts on average: the samples at the cycle starts sit at the bottom of the
    in-cycle response, ``T/(1 - a) - tau - T/2`` later than the continuous current's mean
    (``a = exp(-T/tau)``; about ``T²/(12 tau)``, and ``T/2`` for an ideal loop)."""
    dt = 1.0 / loop.fs_hz
    if loop.tau_s <= 0.0:
        return 0.5 * dt
    a = math.exp(-dt / loop.tau_s)
    return dt / (1.0 - a) - loop.tau_s - 0.5 * dt


def applied_current(command_a: FloatArray, loop: CurrentLoop) -> FloatArray:
    """The current [A] that a command [A] held over each cycle produces in ``loop``, as the
    mechanics feel it, sampled like the command: the loop starts at rest (the power stage just
    enabled), answers ``dead_cycles`` late through ``1/(tau*s + 1)`` (the module's model), and
    the samples are re-timed by :func:`ripple_offset_s` so that a smooth torque through them
    equals the torque the mechanics integrate. Columns of a 2-D ``command_a`` are separate
    commands."""
    u = np.asarray(command_a, dtype=np.float64)
    dt = 1.0 / loop.fs_hz
    a = math.exp(-dt / loop.tau_s) if loop.tau_s > 0.0 else 0.0
    lag = loop.dead_cycles + 1
    n = u.shape[0]
    shifted = np.zeros_like(u)
    if n > lag:
        shifted[lag:] = u[: n - lag]
    i = signal.lfilter([1.0 - a], [1.0, -a], shifted, axis=0)
    k = np.arange(n, dtype=np.float64)
    ahead = k + ripple_offset_s(loop) / dt
    if i.ndim == 1:
        return np.asarray(np.interp(ahead, k, i), dtype=np.float64)
    return np.column_stack([np.interp(ahead, k, col) for col in i.T])
