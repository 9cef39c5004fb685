"""What a planned move will ask of the axis, from rough mechanics with their uncertainty (the
probe move's fit): the peak current, and the peak of the torque the position loop must bring up
without feedforward (what the following error scales with). Pure numpy, SI units.

    torque = J*a + B*w + Mf*sign(w) + Ma        current = torque / Kt

The bound adds, for each parameter, ``z`` standard errors times the largest |regressor| along
the move, then the relative ``margin``: an upper bound of the peak, not a best guess.
"""

from __future__ import annotations

import math

import numpy as np

from .fit import Identification
from .signals import FloatArray

#: standard errors added to each parameter in a bound (about 95 % each)
Z_BOUND = 2.0
#: relative margin on every predicted peak (the probe's model is rough)
MARGIN = 0.2


def _sign(w: FloatArray, at_rest: float) -> FloatArray:
    return np.where(w > 0, 1.0, np.where(w < 0, -1.0, at_rest))


def peak_torque_bound_nm(
    velocity_rad_s: FloatArray,
    acceleration_rad_s2: FloatArray,
    ident: Identification,
    z: float = Z_BOUND,
    margin: float = MARGIN,
) -> float:
    """Upper bound of the peak |torque| [N·m] along a move (velocity [rad/s], acceleration
    [rad/s²] per sample) on the axis ``ident``: the model's peak (friction counting both ways at
    standstill, as a breakaway does) plus ``z`` standard errors per parameter, times
    ``1 + margin``."""
    w = np.asarray(velocity_rad_s, dtype=np.float64)
    a = np.asarray(acceleration_rad_s2, dtype=np.float64)
    j, b, mf, ma = (e.value for e in ident.estimates)
    spread = sum(
        z * e.stderr * float(np.max(np.abs(r)))
        for e, r in zip(ident.estimates, (a, w, np.ones_like(w), np.ones_like(w)), strict=True)
    )
    peak = 0.0
    for at_rest in (1.0, -1.0):
        torque = j * a + b * w + abs(mf) * _sign(w, at_rest) + ma
        peak = max(peak, float(np.max(np.abs(torque))))
    return (peak + spread) * (1.0 + margin)


def peak_current_bound_a(
    velocity_rad_s: FloatArray,
    acceleration_rad_s2: FloatArray,
    ident: Identification,
    kt_nm_per_a: float,
    margin: float = MARGIN,
) -> float:
    """Upper bound of the peak |current| [A] along a move through Kt [N·m/A]
    (:func:`peak_torque_bound_nm`)."""
    torque = peak_torque_bound_nm(velocity_rad_s, acceleration_rad_s2, ident, margin=margin)
    return torque / abs(kt_nm_per_a)


def dynamic_torque_peak_nm(
    velocity_rad_s: FloatArray, acceleration_rad_s2: FloatArray, ident: Identification
) -> float:
    """Peak of |J*a + B*w| [N·m] along a move: the torque that changes with the motion, which
    the position loop must build up from its error when no feedforward helps (the constant
    torque it holds already before the move starts)."""
    j, b = ident.j_kgm2.value, ident.b_nms_per_rad.value
    torque = abs(j) * np.asarray(acceleration_rad_s2) + abs(b) * np.asarray(velocity_rad_s)
    peak = float(np.max(np.abs(torque)))
    return peak if math.isfinite(peak) else math.inf
