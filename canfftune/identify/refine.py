"""Refine the feedforward's parameters from the tracking error a validation move left.

Iterative feedforward tuning: the error of a run with feedforward is the loop's answer to the
torque the feedforward did not supply. Written in the four basis signals of the feedforward
(acceleration [rad/s²], velocity [rad/s], sign of velocity, constant 1) as the drive applied
them, that missing torque is ``dJ*acc + dB*vel + dMf*sign + dMa``, so

    e = G(dJ*acc + dB*vel + dMf*sign + dMa) + noise

with ``G`` the :class:`~canfftune.identify.loop.LoopResponse` from torque to error. Each basis
signal is passed through ``G`` and the error regressed on them (least squares, QR); the
parameters of the next trial are the present ones plus the correction. Timing the tool knows
(current-loop lag, a torque offset held over a cycle, latency) belongs in the basis signals as
applied, not in the parameters, so the refined parameters stay physical.

Standard errors come from batch means of the scores (the residual is correlated by the loop).
Pure numpy/scipy on SI arrays; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import linalg

from ..errors import IdentificationError
from .loop import LoopResponse
from .signals import FloatArray

#: the four parameters, in the order of the basis signals
NAMES = ("J_kgm2", "B_nms_per_rad", "Mf_nm", "Ma_nm")
#: two-sided 95 % quantile (large sample)
Z95 = 1.959963984540054


@dataclass(frozen=True)
class Correction:
    """The correction to add to J [kg·m²], B [N·m·s/rad], Mf [N·m], Ma [N·m], with standard
    errors, the share of the error's variance it explains and the RMS error it leaves [rad].
    ``fitted`` says which were estimated (a basis the move does not excite is left at 0)."""

    delta: tuple[float, float, float, float]
    stderr: tuple[float, float, float, float]
    fitted: tuple[bool, bool, bool, bool]
    r2: float
    rms_left_rad: float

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


def basis_signals(acc_rad_s2: FloatArray, vel_rad_s: FloatArray) -> FloatArray:
    """The four feedforward basis signals (columns: acceleration, velocity, sign, constant)."""
    a = np.asarray(acc_rad_s2, dtype=np.float64)
    v = np.asarray(vel_rad_s, dtype=np.float64)
    return np.column_stack([a, v, np.sign(v), np.ones_like(v)])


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


def correction(
    error_rad: FloatArray,
    basis: FloatArray,
    response: LoopResponse,
    block_s: float = 0.1,
    min_share: float = 1e-3,
) -> Correction:
    """Regress the tracking error [rad] of a run with feedforward on the ``basis`` signals (as
    from :func:`basis_signals`, as the drive applied them) passed through ``response``.
    A basis whose filtered signal is below ``min_share`` of the largest one (not excited) is
    not fitted. Raises IdentificationError for mismatched or non-finite input."""
    e = np.asarray(error_rad, dtype=np.float64)
    phi = np.asarray(basis, dtype=np.float64)
    if phi.ndim != 2 or phi.shape != (e.size, 4):
        raise IdentificationError(f"basis must be {e.size} x 4, got {phi.shape}")
    if not (np.all(np.isfinite(e)) and np.all(np.isfinite(phi))):
        raise IdentificationError("tracking error or basis has NaN/inf samples")
    cols = np.column_stack([response.apply(phi[:, k]) for k in range(4)])
    size = np.sqrt(np.mean(cols**2, axis=0))
    scale = np.where(size > 0, size, 1.0)
    use = size > min_share * float(np.max(size))
    x = cols[:, use] / scale[use]
    q, r = linalg.qr(x, mode="economic")
    theta = linalg.solve_triangular(r, q.T @ e)
    resid = e - x @ theta
    r_inv = linalg.solve_triangular(r, np.eye(r.shape[0]))
    block = max(int(round(block_s * response.fs_hz)), 1)
    se = _batch_stderr(x, resid, r_inv, block)
    delta, stderr = np.zeros(4), np.full(4, math.nan)
    delta[use] = theta / scale[use]
    stderr[use] = se / scale[use]
    sst = float(e @ e)
    r2 = 1.0 - float(resid @ resid) / sst if sst > 0 else 0.0
    return Correction(
        tuple(float(v) for v in delta),  # type: ignore[arg-type]
        tuple(float(v) for v in stderr),  # type: ignore[arg-type]
        tuple(bool(u) for u in use),  # type: ignore[arg-type]
        r2,
        float(np.sqrt(np.mean(resid**2))),
    )
