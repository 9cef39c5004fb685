"""Linear least squares by QR with standard errors that hold for correlated residuals.

One Householder QR of ``[A | b]`` gives R and Qᵀb without forming Q (never the normal
equations). The condition number is that of the column-scaled regressors (R times the inverse
column scales: scaling commutes with QR). The covariance is the sandwich
(AᵀA)⁻¹ Ω (AᵀA)⁻¹ with Ω from the scores summed over blocks of rows (batch means): a filtered
signal's residuals are correlated over the filter's length, and blocks several times that long
make their sums nearly independent. Pure numpy/scipy; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import linalg

from .signals import FloatArray


@dataclass(frozen=True)
class Solution:
    """The least-squares solution: coefficients and their standard errors (the regressors'
    units), R², residual sum of squares, condition number of the scaled regressors (inf, and
    NaN coefficients, where a scaled column is dependent on the others exactly)."""

    x: FloatArray
    se: FloatArray
    r2: float
    rss: float
    cond: float


def batch_omega(a: FloatArray, resid: FloatArray, block: int) -> FloatArray:
    """Ω of the covariance (AᵀA)⁻¹ Ω (AᵀA)⁻¹ with correlated residuals: from sums of the
    scores a_t*e_t over blocks of ``block`` rows (batch means; fewer than 8 blocks: the
    scores' outer products times ``block``)."""
    n, p = a.shape
    nb = n // block
    if nb >= 8:
        m = nb * block
        e = resid[:m].reshape(nb, block)
        sums = np.column_stack(
            [
                np.einsum("kb,kb->k", np.ascontiguousarray(a[:m, j]).reshape(nb, block), e)
                for j in range(p)
            ]
        )
        return np.asarray(sums.T @ sums * (n / m))
    g = a * resid[:, None]
    return np.asarray(g.T @ g * block)


def solve_qr(a_mat: FloatArray, b_vec: FloatArray, block: int) -> Solution:
    """``a_mat @ x ≈ b_vec`` (every column of ``a_mat`` non-zero) by QR, with batch-means
    standard errors over blocks of ``block`` rows (module docstring)."""
    n, k = a_mat.shape
    scale = np.sqrt(np.einsum("ij,ij->j", a_mat, a_mat) / n)
    aug = np.empty((n, k + 1), order="F")
    aug[:, :k] = a_mat
    aug[:, k] = b_vec
    (geqrf,) = linalg.get_lapack_funcs(("geqrf",), (aug,))
    packed = geqrf(aug, overwrite_a=True)[0]
    r_aug = np.triu(packed[: k + 1, : k + 1])
    r, qtb = r_aug[:k, :k], r_aug[:k, k]
    r_s = r / scale  # R of the scaled columns
    if not float(np.min(np.abs(np.diag(r_s)))) > 0:
        nan = np.full(k, math.nan)
        return Solution(nan, nan, math.nan, math.nan, math.inf)
    cond = float(np.linalg.cond(r_s))
    x = linalg.solve_triangular(r, qtb, check_finite=False)
    resid = b_vec - a_mat @ x
    r_inv = linalg.solve_triangular(r_s, np.eye(k), check_finite=False)
    ata_inv = r_inv @ r_inv.T  # of the scaled columns
    omega = batch_omega(a_mat, resid, block) / np.outer(scale, scale)  # scaled scores
    cov_s = ata_inv @ omega @ ata_inv
    se = np.sqrt(np.maximum(np.diag(cov_s), 0.0)) / scale
    ss_tot = float(np.var(b_vec) * n)
    rss = float(resid @ resid)
    r2 = 1.0 - rss / ss_tot if ss_tot > 0 else 0.0
    return Solution(x, se, r2, rss, cond)
