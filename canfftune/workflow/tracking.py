"""The tracking error of the validation moves: without and with feedforward, peak and RMS in
position counts (:func:`tracking_of`), what a run reports of them (:class:`Tracking`), and the
samples a capture glitch did not disturb (:func:`undisturbed`: the tracking error and the loop
fit of :mod:`.validation` use only those)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..drive.recording import Recording
from ..errors import ValidationError


@dataclass(frozen=True)
class Tracking:
    """Tracking error of the validation move, position counts."""

    peak_before_counts: float
    peak_after_counts: float
    rms_before_counts: float
    rms_after_counts: float

    @property
    def ratio(self) -> float:
        """Peak without / with feedforward (inf for a zero error with it)."""
        return (
            self.peak_before_counts / self.peak_after_counts
            if self.peak_after_counts > 0
            else math.inf
        )

    def as_dict(self) -> dict[str, float]:
        """The fields and the ratio, for JSON."""
        return {
            "peak_before_counts": self.peak_before_counts,
            "peak_after_counts": self.peak_after_counts,
            "ratio": self.ratio,
            "rms_before_counts": self.rms_before_counts,
            "rms_after_counts": self.rms_after_counts,
        }


def ratio_text(ratio: float) -> str:
    """A ratio as a person reads it: ``3952x``, ``42.5x``, ``1.73x`` (no exponent), ``infx``
    for an error cut to nothing, ``n/a`` for none."""
    if math.isnan(ratio):
        return "n/a"
    if math.isinf(ratio):
        return "infx"
    digits = 0 if abs(ratio) >= 100 else 1 if abs(ratio) >= 10 else 2
    return f"{ratio:.{digits}f}x"


#: after a sample a motion path marked invalid (a host glitch), the axis' answer to it is not
#: the feedforward's doing for this long [s]: left out of the tracking error and the loop fit
GLITCH_SETTLE_S = 0.05


def undisturbed(valid: NDArray[np.float64] | None, fs_hz: float) -> NDArray[np.bool_] | None:
    """The samples at ``fs_hz`` [Hz] that neither a motion path marked invalid (``valid`` 0)
    nor follow one by less than :data:`GLITCH_SETTLE_S` (None: all are)."""
    if valid is None:
        return None
    bad = np.asarray(valid) < 0.5
    if not bad.any():
        return None
    reach = max(int(round(GLITCH_SETTLE_S * fs_hz)), 1)
    hit = np.convolve(bad.astype(np.float64), np.ones(reach + 1))[: bad.size] > 0
    return np.asarray(~hit)


def tracking_of(rec: Recording) -> tuple[float, float]:
    """Peak and RMS of |position demand - position actual| [counts], from the first moving
    sample of the demand to the end (the settling standstill before it is not counted), over
    the :func:`undisturbed` samples."""
    demand = rec.channels["position_demand"]
    moving = np.flatnonzero(demand != demand[0])
    start = max(int(moving[0]) - 1, 0) if moving.size else 0
    e = (demand - rec.channels["position_actual"])[start:]
    ok = undisturbed(rec.valid, rec.fs_hz)
    if ok is not None:
        ok = ok[start:]
        if not ok.any():
            raise ValidationError("every sample of the validation move was hit by a host glitch")
        e = e[ok]
    return float(np.max(np.abs(e))), float(np.sqrt(np.mean(e**2)))
