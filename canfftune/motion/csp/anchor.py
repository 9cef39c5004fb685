"""Where the axis holds once enabled: a move with torque offsets starts from there.

Enabling releases the axis under its constant load before the first torque offset acts: the
drive takes the offset the RPDO carries (streamed from before the enable) only at the first
SYNC after it, and its interpolator at the segment that follows, 1-4 SYNC periods after the
enable depending on where in the period the enable lands, which is the host's timing. A
standard drive holds the target it had; the axis sags under the load until the offset acts and
then sticks in its friction a few counts off that target, where the loop's integrator winds up
for the whole standstill before the move and rings out after the start (the simulated paper
axis at 500 Hz with the measured host timing: 5-9 counts of sag, 20-35 counts of error after
the start whatever the gains; an ideal host lands its enable 3 cycles before the offset acts,
1.5-2.7 counts, 9-11 counts). So a move streamed with torque offsets holds its first target for
:data:`HOLD_AFTER_ENABLE_S` after the drive reports Operation Enabled, reads where the axis
stands (position actual, 0x6064) and starts its targets there: the loop then holds without
error and the start no longer depends on when the enable landed. The targets step there within
the move's leading standstill, at most one count per SYNC over at least :data:`RAMP_S`: a step
of the whole sag in one SYNC period kicks the loop's derivative term hard enough to tear the
axis out of its friction (at 1250 Hz, 2 loop cycles per SYNC, 8 counts at once left the axis
1.3 counts off the new target).
"""

from __future__ import annotations

import math

import numpy as np

from ...bus.clock import Clock
from ...drive.drive import Drive
from ...drive.units import FloatArray

#: how long the drive holds the move's first target after enabling before the tool reads
#: where the axis stands [s]: the offset acts within 4 SYNC periods, the axis stands a few
#: milliseconds later
HOLD_AFTER_ENABLE_S = 0.02
#: at least this many SYNC periods
HOLD_AFTER_ENABLE_PERIODS = 6
#: the targets step to where the axis holds over at least this long [s]
RAMP_S = 0.01


def held_position(drive: Drive, clock: Clock, period_s: float) -> int:
    """Position actual [counts] once the just-enabled drive held its target for
    :data:`HOLD_AFTER_ENABLE_S` (at least :data:`HOLD_AFTER_ENABLE_PERIODS` SYNC periods of
    ``period_s`` [s])."""
    hold = max(HOLD_AFTER_ENABLE_S, HOLD_AFTER_ENABLE_PERIODS * period_s)
    clock.sleep_until(clock.now() + hold)
    return int(drive.read("position_actual"))


def anchored_targets(targets: FloatArray, shift: int, cycle_hz: float) -> FloatArray:
    """``targets`` [counts] moved by ``shift`` counts, the first ones (within the leading
    standstill, one per SYNC at ``cycle_hz`` [Hz]) stepping from ``targets[0]`` (the target
    the drive holds) to the moved one at most one count per SYNC over at least
    :data:`RAMP_S` (module docstring)."""
    out = np.asarray(targets + shift, dtype=np.float64)
    if shift == 0 or targets.size == 0:
        return out
    moving = np.flatnonzero(targets != targets[0])
    still = int(moving[0]) if moving.size else targets.size
    k = min(max(math.ceil(RAMP_S * cycle_hz), abs(shift)), still)
    if k > 1:
        out[:k] = targets[0] + np.rint(np.arange(1, k + 1) / k * shift)
    return out
