"""The old SYNC-stepped CSP drive, kept as a test accelerator (``DriveOptions.lockstep``).

While it follows setpoints (CSP, Operation Enabled) the axis advances only on SYNC: SYNC ``k``
takes the target ``p_k`` (the RPDO data received before it), then the drive computes the loop
cycles ``ceil(k r) .. ceil((k+1) r) - 1`` (counted from enabling, ``r = Fs * period``, need not be
whole), the demand moving from ``p_{k-1}`` to ``p_k`` on the parabola through ``p_{k-2}, p_{k-1},
p_k`` (DesVel/DesAcc its derivatives, ``ff_lead_cycles`` ahead) and the torque offset
interpolated linearly from the previous one; then every synchronous TPDO goes out at once with
what the next cycle samples. No SYNC, no time for the axis: a run depends on the frames only.
A real drive does none of this; the drive says so in 0x2FF0:0 = 1.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .csp import SimCspDrive

_FF_ATTRS = ("kaff", "kb", "kfff", "kc", "ff_lead_cycles")


class Lockstep:
    """Per-SYNC stepping of one drive (module docstring)."""

    def __init__(self, drive: SimCspDrive) -> None:
        self.drive = drive
        self._one = np.zeros(1, dtype=np.int32)
        self.reset(0.0)

    def reset(self, hold: float) -> None:
        """Setpoint history on enabling: hold where the demand is."""
        self.hist = (hold, hold)
        self.offset_prev = 0

    def advance(self, k: int) -> None:
        """Compute the loop cycles of SYNC period ``k`` (since enabling).

        Each cycle is a one-entry program on the axis with the cycle's feedforward passed as
        its ``kc`` (the gains themselves are set back before the World's lock is released, so
        SDO never sees the difference)."""
        axis = self.drive.axis
        gains = {attr: getattr(axis, attr) for attr in _FF_ATTRS}
        try:
            for attr in _FF_ATTRS:
                setattr(axis, attr, 0.0)
            self._cycles(k, gains)
        finally:
            for attr, value in gains.items():
                setattr(axis, attr, value)

    def _cycles(self, k: int, g: dict[str, float]) -> None:
        drive = self.drive
        axis, r, config = drive.axis, drive.cycles_per_sync, drive.config
        p2, p1 = self.hist
        p0 = drive.target
        c1, c2 = 0.5 * (p0 - p2), 0.5 * (p0 - 2.0 * p1 + p2)
        lead = g["ff_lead_cycles"] / r
        per_mille = drive.std.offset_counts(1.0)  # current counts per mille of rated torque
        o1, o0 = self.offset_prev * per_mille, drive.torque_offset * per_mille
        fa, fv = drive.unit_factors
        acc = 2.0 * c2 / (r * r) * fa * g["kaff"]
        lsb = config.program_lsb_per_count
        s0 = k * r
        for j in range(math.ceil(s0), math.ceil(s0 + r)):
            f = (j - s0) / r
            vel = (c1 + 2.0 * c2 * (f + lead)) / r
            axis.kc = (
                g["kc"]
                + o1
                + f * (o0 - o1)
                + acc
                + g["kb"] * vel * fv
                + g["kfff"] * float(np.sign(vel))
            )
            demand = p1 + f * (c1 + f * c2)
            self._one[0] = round((demand - axis.demand_counts) * lsb)
            axis.start_program(self._one)
            axis.advance(1)
            if axis.fault_code:
                drive.fault(int(axis.fault_code))
                break
        self.hist = (p1, p0)
        self.offset_prev = drive.torque_offset
