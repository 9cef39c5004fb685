"""The validation without feedforward records until the axis has settled.

Without feedforward the position loop alone carries the move, and its integral action leaves an
error that decays slowly after the demand stops (the paper axis: ~2100 counts when the demand
stops, ringing at ~1.4 Hz with a time constant of ~0.9 s). Disabling then would let the brake
catch a moving axis, and a recording cut there hides how the loop settles. So that move is
played with a standstill appended (:func:`with_settle`): long enough for the slowest mode of the
loop's fitted response (torque -> following error, :class:`~canfftune.identify.loop.LoopResponse`)
to decay to :data:`SETTLE_SHARE` of its start, at most :data:`SETTLE_MAX_S` (also without a
model). The recording is then measured (:func:`settling`): the axis has settled once the
following error stays within :data:`SETTLE_SHARE` of the move's peak to the end.

The tracking error the run reports is still taken over the validation move itself (its samples
up to the end of the planned move), so it compares like with like with the runs with
feedforward, which need no settling time.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..drive.recording import Recording
from ..identify.loop import LoopResponse
from ..identify.signals import FloatArray
from ..planning.trajectory import Trajectory, concatenate, hold

#: settled: the following error within this share of the move's peak (a 5 % settling band)
SETTLE_SHARE = 0.05
#: the longest standstill recorded after the move [s] (also the one without a loop model)
SETTLE_MAX_S = 6.0
#: ... and it stays in the band at least this long to the end of the recording [s] (a ringing
#: error passes through the band at every zero crossing)
SETTLE_HOLD_S = 0.1


def slowest_time_constant_s(response: LoopResponse) -> float:
    """Time constant [s] of the slowest pole of ``response`` (inf: not stable)."""
    poles = np.roots(np.asarray(response.a, dtype=np.float64))
    r = float(np.max(np.abs(poles), initial=0.0))
    if r >= 1.0:
        return math.inf
    if r <= 0.0:
        return 0.0
    return -1.0 / (response.fs_hz * math.log(r))


def settle_time_s(response: LoopResponse | None) -> float:
    """How long [s] the loop takes to settle after a move: its slowest mode decayed to
    :data:`SETTLE_SHARE`, at most :data:`SETTLE_MAX_S` (the most, too, without a model)."""
    if response is None:
        return SETTLE_MAX_S
    tau = slowest_time_constant_s(response)
    return min(tau * math.log(1.0 / SETTLE_SHARE) + SETTLE_HOLD_S, SETTLE_MAX_S)


def _stopped_at(demand: FloatArray) -> int:
    """The sample from which ``demand`` no longer changes (0 if it never does)."""
    moving = np.flatnonzero(np.diff(demand) != 0)
    return int(moving[-1]) + 1 if moving.size else 0


def with_settle(traj: Trajectory, settle_s: float) -> Trajectory:
    """``traj`` with a standstill at its end so that it ends ``settle_s`` [s] after the
    demand last moved (nothing is added where its own standstill is that long)."""
    last = _stopped_at(traj.position_rad)
    extra = settle_s - (len(traj) - 1 - last) / traj.fs_hz
    if extra <= 0.5 / traj.fs_hz:
        return traj
    end = float(traj.position_rad[-1])
    return concatenate([traj, hold(traj.fs_hz, extra, end)])


@dataclass(frozen=True)
class Settling:
    """How a recorded move settled: the band [counts] (:data:`SETTLE_SHARE` of its peak
    error), the time after the demand stopped at which the error entered it for good [s]
    (None: it had not by the end), the error and speed at the end [counts, counts/s] and the
    time recorded after the demand stopped [s]."""

    band_counts: float
    settled_after_s: float | None
    end_error_counts: float
    end_speed_counts_s: float
    recorded_after_s: float

    def describe(self, what: str) -> str:
        """One line for the run's notes."""
        if self.settled_after_s is not None:
            return (
                f"{what} settled {self.settled_after_s:.2f} s after the demand stopped (following "
                f"error within {self.band_counts:.4g} counts, {SETTLE_SHARE:.0%} of its peak)"
            )
        return (
            f"{what} had not settled {self.recorded_after_s:.2f} s after the demand stopped: "
            f"{self.end_error_counts:.4g} counts of following error and "
            f"{self.end_speed_counts_s:.4g} counts/s at the end (band "
            f"{self.band_counts:.4g} counts)"
        )


def settling(rec: Recording) -> Settling:
    """Measure how ``rec`` (position demand and actual [counts]) settled after its demand
    stopped (:class:`Settling`)."""
    demand = np.asarray(rec.channels["position_demand"], dtype=np.float64)
    actual = np.asarray(rec.channels["position_actual"], dtype=np.float64)
    e = demand - actual
    stop = _stopped_at(demand)
    band = SETTLE_SHARE * float(np.max(np.abs(e), initial=0.0))
    outside = np.flatnonzero(np.abs(e[stop:]) > band)
    tail, fs = e.size - stop, rec.fs_hz
    entered = int(outside[-1]) + 1 if outside.size else 0  # samples after the stop
    settled = entered / fs if (tail - 1 - entered) / fs >= SETTLE_HOLD_S else None
    k = max(e.size - 1 - max(int(round(0.01 * fs)), 1), 0)  # speed over the last 10 ms
    speed = abs(float(actual[-1] - actual[k])) * fs / max(e.size - 1 - k, 1)
    return Settling(band, settled, float(e[-1]) if e.size else 0.0, speed, (tail - 1) / fs)


def move_part(rec: Recording, n: int) -> Recording:
    """``rec`` up to the ``n``-th sample of the move it recorded (its recording may begin at
    ``rec.start``): the validation move without the standstill :func:`with_settle` appended
    (module docstring)."""
    n -= rec.start
    if n >= min((c.size for c in rec.channels.values()), default=0):
        return rec
    valid = None if rec.valid is None else rec.valid[:n]
    cut = {k: v[:n] for k, v in rec.channels.items()}
    return dataclasses.replace(rec, channels=cut, valid=valid)
