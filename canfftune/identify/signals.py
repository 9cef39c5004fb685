"""Signal conditioning for identification: zero-phase filter, derivative, current-loop model,
low-speed exclusion. Pure numpy/scipy, SI units, no I/O.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage, signal

from ..errors import IdentificationError

FloatArray = NDArray[np.float64]


def lowpass_zero_phase(x: FloatArray, fs_hz: float, cutoff_hz: float, order: int) -> FloatArray:
    """Zero-phase Butterworth low-pass (forward and backward, scipy.signal.sosfiltfilt).

    ``x`` may be 1-D or 2-D (filtered along the last axis), so several signals pass through the
    very same filter in one call. The effective magnitude response is the square of the
    Butterworth's, with no phase shift.
    """
    sos = signal.butter(order, cutoff_hz, btype="low", fs=fs_hz, output="sos")
    return np.asarray(signal.sosfiltfilt(sos, x, axis=-1), dtype=np.float64)


def derivative(x: FloatArray, dt_s: float) -> FloatArray:
    """d/dt of a uniformly sampled signal [unit/s]: fourth-order central differences inside,
    second-order one-sided at the two samples of each end."""
    x = np.asarray(x, dtype=np.float64)
    n = x.size
    if n < 5:
        return np.asarray(np.gradient(x, dt_s), dtype=np.float64) if n > 1 else np.zeros_like(x)
    d = np.empty_like(x)
    d[2:-2] = (x[:-4] - 8.0 * x[1:-3] + 8.0 * x[3:-1] - x[4:]) / (12.0 * dt_s)
    d[:2] = np.gradient(x[:4], dt_s, edge_order=2)[:2]
    d[-2:] = np.gradient(x[-4:], dt_s, edge_order=2)[-2:]
    return d


def current_loop_model(command_a: FloatArray, fs_hz: float, tau_s: float) -> FloatArray:
    """The current the first-order current loop delivers for a command held over each cycle.

    Exact zero-order-hold discretisation of 1/(tau*s + 1): the current sampled at the start of
    cycle k results from the commands of cycles < k, ``i[k] = a*i[k-1] + (1-a)*u[k-1]`` with
    ``a = exp(-T/tau)``. The first sample starts settled at the first command. [A] in, [A] out.
    """
    u = np.asarray(command_a, dtype=np.float64)
    if tau_s <= 0.0:
        # an ideal loop still acts one cycle later (zero-order hold)
        return np.concatenate([u[:1], u[:-1]])
    a = math.exp(-1.0 / (fs_hz * tau_s))
    b_coef, a_coef = [0.0, 1.0 - a], [1.0, -a]
    zi = signal.lfilter_zi(b_coef, a_coef) * (u[0] if u.size else 0.0)
    out, _ = signal.lfilter(b_coef, a_coef, u, zi=zi)
    return np.asarray(out, dtype=np.float64)


def keep_mask(
    speed_rad_s: FloatArray, min_speed_rad_s: float, guard_samples: int
) -> NDArray[np.bool_]:
    """Samples to keep: |speed| >= min_speed, and no slower sample within ``guard_samples``
    either side (static friction and reversals break the model there)."""
    slow = np.abs(speed_rad_s) < min_speed_rad_s
    if guard_samples > 0 and slow.any():
        slow = ndimage.maximum_filter1d(
            slow.astype(np.uint8), size=2 * guard_samples + 1, mode="constant", cval=0
        ).astype(bool)
    return np.asarray(~slow)


def bridge_invalid(x: FloatArray, valid: NDArray[np.bool_] | None) -> FloatArray:
    """``x`` with its invalid samples (``valid`` False) replaced by the straight line between
    the valid ones around them (the filter then sees no step; the fit leaves them out)."""
    x = np.asarray(x, dtype=np.float64)
    if valid is None or bool(np.all(valid)) or not np.any(valid):
        return x
    k = np.arange(x.size, dtype=np.float64)
    return np.asarray(np.interp(k, k[valid], x[valid]), dtype=np.float64)


def valid_mask(valid: FloatArray | NDArray[np.bool_] | None) -> NDArray[np.bool_] | None:
    """The samples a ``valid`` column (0/1 or bool) keeps (None: all); IdentificationError if
    fewer than two."""
    if valid is None:
        return None
    ok = np.asarray(valid, dtype=np.float64) > 0.5
    if ok.all():
        return None
    if int(ok.sum()) < 2:
        raise IdentificationError("no sample of the trace is valid (its valid column is 0)")
    return np.asarray(ok)


def runs(mask: NDArray[np.bool_]) -> list[slice]:
    """The runs of True in ``mask``, in order."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], np.asarray(mask).astype(np.int8), [0]])))
    return [slice(int(s), int(e)) for s, e in zip(edges[::2], edges[1::2], strict=True)]
