"""What a CSP drive adds along a move, per SYNC period: the basis of the prediction and the
refinement of the gains on the CSP path (:meth:`~.path.CspPath.feedforward_basis`).

Both ways the feedforward reaches a CSP drive are held over a SYNC period, the one in which the
drive's demand moves from setpoint ``j - 1`` to ``j`` (row ``j``):

- **torque offsets** (0x60B2, computed upstream): each is the trajectory's mean torque over that
  period, a lead ahead (:func:`~.upstream.offset_basis`);
- **the drive's own gains**, acting on its linearly interpolated demand: over that period
  DesVel is the segment's slope ``(p_j - p_{j-1}) / T`` (the mean velocity, a staircase) and
  DesAcc the velocity step at its start spread over it ``(v_j - v_{j-1}) / T``
  (:func:`segment_basis`). A drive that interpolates linearly does not know the next target, so
  no lead reaches these. Modelled as the trajectory's velocity and acceleration at the sample
  instead, the velocity term acts half a period earlier than the model says and the refinement
  folds ``B * T / 2`` into J (-1.2 % at 500 Hz on the paper's axis).

Pure numpy, no I/O.
"""

from __future__ import annotations

import numpy as np

from ...drive.units import FloatArray
from ...identify.current_loop import CurrentLoop, applied_current
from ...identify.refine import FeedforwardBasis
from ..path import demand_rows


def segment_basis(position_rad: FloatArray, cycle_hz: float) -> FloatArray:
    """The n x 4 inputs (acceleration [rad/s²], velocity [rad/s], sign of velocity, 1) of a
    drive's own feedforward over the SYNC periods of the setpoints ``position_rad`` [rad], one
    per SYNC at ``cycle_hz`` [Hz], interpolated linearly: row ``j`` is held over the period from
    setpoint ``j - 1`` to ``j`` (module docstring); row 0 is at rest."""
    p = np.asarray(position_rad, dtype=np.float64)
    vel = np.diff(p, prepend=p[:1]) * cycle_hz
    acc = np.diff(vel, prepend=0.0) * cycle_hz
    return demand_rows(acc, vel)


def chord_offset(acceleration_rad_s2: FloatArray, cycle_hz: float) -> FloatArray:
    """How far [rad] the motion a drive's position loop follows lies ahead of its setpoints,
    one per SYNC at ``cycle_hz`` [Hz], at the trajectory's ``acceleration_rad_s2`` [rad/s²]:
    the drive's demand runs along the chords between setpoints, whose mean over a period lies
    ``a * T**2 / 12`` off the curve through them (on the side it bends to); the loop, far slower
    than the SYNC rate, follows that mean, while the tracking error is sampled at the setpoints.
    So even exact feedforward leaves ``-a * T**2 / 12`` (2.1 counts of the paper axis at 1000
    rad/s² and 250 Hz; at 1250 Hz 0.08), which a refinement that ignored it folded into J
    (+0.6..+0.9 % at 250 Hz)."""
    period = 1.0 / cycle_hz
    return np.asarray(acceleration_rad_s2, dtype=np.float64) * (period * period / 12.0)


def period_basis(
    nominal: FloatArray, held: FloatArray, cycle_hz: float, loop: CurrentLoop
) -> FeedforwardBasis:
    """The basis of a CSP move whose feedforward inputs ``held`` (n x 4, row ``j`` held over the
    period that *ends* at sample ``j``) go through the current loop ``loop``; ``nominal``: the
    motion the position loop follows. :func:`~canfftune.identify.current_loop.applied_current`
    takes command ``k`` to act over the period that *starts* at sample ``k``: one row earlier.
    Where the drive's loop ticks within the period is not known, so the timing within the cycle
    is left free (:attr:`~canfftune.identify.refine.FeedforwardBasis.free_timing`); the demand
    offset is the chords' (:func:`chord_offset`)."""
    rows = np.vstack([held[1:], held[-1:]])
    return FeedforwardBasis(
        nominal,
        applied_current(rows, loop),
        cycle_hz,
        free_timing=True,
        demand_offset_rad=chord_offset(nominal[:, 0], cycle_hz),
    )
