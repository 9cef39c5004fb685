"""The tracking error of the validation moves: without and with feedforward, peak and RMS in
position counts (:func:`tracking_of`), and what a run reports of them (:class:`Tracking`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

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


#: after a sample a motion path marked invalid (a host glitch), the axis' answer to it is not
#: the feedforward's doing for this long [s]: left out of the tracking error
GLITCH_SETTLE_S = 0.05


def tracking_of(rec: Recording) -> tuple[float, float]:
    """Peak and RMS of |position demand - position actual| [counts], from the first moving
    sample of the demand to the end (the settling standstill before it is not counted), without
    the samples a motion path marked invalid and :data:`GLITCH_SETTLE_S` after each."""
    demand = rec.channels["position_demand"]
    moving = np.flatnonzero(demand != demand[0])
    start = max(int(moving[0]) - 1, 0) if moving.size else 0
    err = rec.channels.get("position_error")  # recorded by the drive, where it can
    if err is not None:
        e = np.asarray(err[start:], dtype=np.float64)
    else:
        e = (demand - rec.channels["position_actual"])[start:]
    if rec.valid is not None:
        bad = np.asarray(rec.valid[start:]) < 0.5
        if bad.any():
            reach = max(int(round(GLITCH_SETTLE_S * rec.fs_hz)), 1)
            kernel = np.ones(reach + 1)
            bad = np.convolve(bad.astype(np.float64), kernel)[: bad.size] > 0
            if bad.all():
                raise ValidationError(
                    "every sample of the validation move was hit by a host glitch"
                )
            e = e[~bad]
    return float(np.max(np.abs(e))), float(np.sqrt(np.mean(e**2)))
