"""The upstream controller of ``csp.feedforward = "torque_offset"``: a drive without gain
objects gets its feedforward as torque offsets (0x60B2) streamed with the setpoints.

:class:`UpstreamGains` is the :class:`~canfftune.drive.gains.GainStore` of such a path: the
gains the drive has no objects for are kept in the tool (read, written, verified and
stored-as like any gain, but never on the bus, and not part of a backup: the drive has nothing
to restore); the others stay the drive's. :func:`torque_offsets` evaluates them along a run.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ...config.objects import GAIN_NAMES
from ...drive.gains import GainStore
from ...drive.units import DriveUnits, FloatArray
from ...errors import DriveError
from ...planning.trajectory import Trajectory
from ..path import demand_rows


class UpstreamGains:
    """Gains ``names`` in the tool, the rest in ``drive_gains`` (module docstring)."""

    def __init__(self, drive_gains: GainStore, names: tuple[str, ...]) -> None:
        self.inner = drive_gains
        self.names = names
        self._values: dict[str, float] = {}

    def current(self) -> dict[str, float] | None:
        """The upstream controller's gains (drive units), None while it has none."""
        if not self.names or not any(self._values.values()):
            return None
        return {n: self._values.get(n, 0.0) for n in self.names}

    def read(self) -> dict[str, float | int]:
        """The drive's gains and the upstream ones set so far."""
        out = self.inner.read()
        out.update(self._values)
        return out

    def write(self, values: Mapping[str, float | int]) -> None:
        """Upstream gains kept here, the others written to the drive."""
        self.inner.write({n: v for n, v in values.items() if n not in self.names})
        self._values.update({n: float(v) for n, v in values.items() if n in self.names})

    def verify(self, values: Mapping[str, float | int]) -> dict[str, float | int]:
        """The drive's gains read back, the upstream ones as kept."""
        back = self.inner.verify({n: v for n, v in values.items() if n not in self.names})
        back.update({n: self._values[n] for n in values if n in self.names})
        return back

    def stored_value(self, name: str, value: float) -> float | int:
        """An upstream gain is kept as a float; a drive gain as its object stores it."""
        return float(value) if name in self.names else self.inner.stored_value(name, value)


def upstream_names(objects: Mapping[str, object]) -> tuple[str, ...]:
    """The gains a torque-offset path keeps upstream: those the drive has no object for."""
    return tuple(n for n in GAIN_NAMES if n not in objects)


def offset_basis(traj: Trajectory, n: int, cycle_hz: float, lead_s: float) -> FloatArray:
    """The n x 4 basis (acceleration [rad/s²], velocity [rad/s], sign of velocity, 1) of ``n``
    torque offsets at ``cycle_hz`` [Hz]: offset ``j`` travels with setpoint ``j`` and the drive
    holds it over the SYNC period in which its demand moves from setpoint ``j - 1`` to ``j``, so
    each column is its mean over that period of the trajectory, ``lead_s`` [s] ahead (the
    current loop's lag)."""
    ts = traj.t_s
    t = ts + lead_s
    cols = demand_rows(
        np.interp(t, ts, traj.acceleration_rad_s2), np.interp(t, ts, traj.velocity_rad_s)
    )
    cum = np.vstack(
        [np.zeros(4), np.cumsum(0.5 * (cols[1:] + cols[:-1]) * np.diff(ts)[:, None], axis=0)]
    )
    period = 1.0 / cycle_hz
    ends = np.minimum(np.arange(n) * period, traj.duration_s)
    starts = np.maximum(ends - period, 0.0)
    span = np.maximum(ends - starts, 1e-12)
    out = np.empty((n, 4))
    for k in range(4):
        mean = (np.interp(ends, ts, cum[:, k]) - np.interp(starts, ts, cum[:, k])) / span
        out[:, k] = np.where(ends > starts, mean, cols[0, k])
    return out


def torque_offsets(
    gains: Mapping[str, float],
    traj: Trajectory,
    n: int,
    cycle_hz: float,
    lead_s: float,
    units: DriveUnits,
    rated_torque_nm: float,
) -> FloatArray:
    """The torque offsets [per mille of the rated torque ``rated_torque_nm`` N·m] of ``n``
    setpoints at ``cycle_hz`` [Hz]: the feedforward of ``gains`` (drive units) over the
    :func:`offset_basis` of the trajectory."""
    basis = offset_basis(traj, n, cycle_hz, lead_s)
    current_a = basis @ units.feedforward_coefficients_a(gains)
    per_mille = np.rint(current_a * units.kt_nm_per_a / rated_torque_nm * 1000.0)
    if np.max(np.abs(per_mille)) > 32767:
        raise DriveError(
            f"the torque offset reaches {np.max(np.abs(per_mille)):.0f} per "
            "mille of the rated torque, beyond 0x60B2's int16"
        )
    return np.asarray(per_mille, dtype=np.float64)
