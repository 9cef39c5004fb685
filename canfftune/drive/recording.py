"""A recording in drive units, and the SI trace made from it (:mod:`canfftune.traces.trace`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..config.profile import RecorderFormat
from ..errors import DriveError
from ..traces.trace import Trace, make_trace
from .layout import Layout
from .units import DriveUnits, FloatArray

#: recorded channel -> trace column, for the currents and positions
_CURRENTS = (("current_actual", "current_a"), ("current_command", "current_cmd_a"))
_POSITIONS = (("position_actual", "position_rad"), ("position_demand", "position_demand_rad"))


@dataclass(frozen=True)
class Recording:
    """What a motion path recorded, in drive units: one column per recorded channel name
    (positions in counts, velocity in the recorder's unit, currents in current counts),
    sampled at ``fs_hz`` [Hz]; ``valid`` (1/0 per sample, None: all valid) marks the samples a
    motion path could not attribute or that a host glitch touched; ``start``: the sample of the
    move's trajectory the recording begins at (a path that held the lead-in instead of playing
    it, ``Move.hold_lead_in``); ``setpoint``: per sample, the index of the move's setpoint the
    drive held then (a path that streams setpoints; None: sample ``k`` holds setpoint ``k``,
    -1: none yet)."""

    fs_hz: float
    channels: Mapping[str, FloatArray]
    valid: FloatArray | None = None
    start: int = 0
    setpoint: NDArray[np.int64] | None = None


def decode_recording(layout: Layout, fs_hz: float, data: bytes) -> Recording:
    """The recorder's data bytes in ``layout`` (:mod:`.layout`: the channels in bit order, how
    the recorder interleaves them, each in its format) as a :class:`Recording` at ``fs_hz``
    [Hz]; DriveError if the bytes are not whole samples or a sample was clipped."""
    n = layout.sample_bytes
    if not layout.channels or len(data) % n:
        raise DriveError(
            f"recorder data is {len(data)} bytes: not whole samples of "
            f"{len(layout.channels)} channels ({n} bytes each)"
        )
    return Recording(fs_hz, layout.decode(data, len(data) // n))


def channels_of(fmt: RecorderFormat, mask: int) -> tuple[str, ...]:
    """The recorder channels whose bits ``mask`` sets (the recorder's channel object)."""
    return tuple(name for name, bit in fmt.bits.items() if mask >> bit & 1)


def _complete(cols: dict[str, FloatArray], fs: float) -> str:
    """Add what a trace needs and the recording lacks (a velocity from the position); the
    velocity convention (``velocity`` metadata). A recording without currents (a validation
    move) stays without: no made-up current column."""
    velocity = "instant"  # re-timed by the drive's own delay
    if "velocity_rad_s" not in cols:
        if "position_rad" not in cols:
            raise DriveError("the recording has neither velocity nor position actual")
        cols["velocity_rad_s"] = np.gradient(cols["position_rad"], 1.0 / fs)
        velocity = "central"
    return velocity


def _valid_column(rec: Recording) -> dict[str, FloatArray]:
    """The trace's ``valid`` column: the motion path's marks (:attr:`Recording.valid`), else a
    recorded ``valid`` channel, else none."""
    valid = rec.valid if rec.valid is not None else rec.channels.get("valid")
    if valid is None:
        return {}
    return {"valid": (np.asarray(valid) != 0).astype(np.float64)}


def to_trace(rec: Recording, units: DriveUnits, metadata: Mapping[str, str]) -> Trace:
    """The SI trace of a recording: positions [rad], velocity [rad/s] re-timed by the drive's
    ``velocity_delay_s`` so that every column describes the same instant, currents [A]. Timed
    at the recording's own rate ``rec.fs_hz`` (a cyclic capture may run below the drive's loop
    rate). A ``valid`` channel (1/0 per sample, from a path that knows which samples it lost or
    made up) becomes the ``valid`` column. The metadata say the drive's loop rate
    (``loop_hz``) and how the velocity column was made (``velocity``)."""
    fs = rec.fs_hz
    n = next(iter(rec.channels.values())).size
    t = np.arange(n, dtype=np.float64) / fs
    cols: dict[str, FloatArray] = {"t_s": t}
    ch = rec.channels
    if "velocity_actual" in ch:
        v = units.recorded_velocity_rad_s(ch["velocity_actual"], fs)
        if units.velocity_delay_s > 0 and n > 1:
            v = np.interp(t + units.velocity_delay_s, t, v)
        cols["velocity_rad_s"] = v
    for src, dst in _CURRENTS:
        if src in ch:
            cols[dst] = units.current_a(ch[src])
    for src, dst in _POSITIONS:
        if src in ch:
            cols[dst] = units.position_rad(ch[src])
    velocity = _complete(cols, fs)
    meta = {
        "kt_nm_per_a": repr(units.kt_nm_per_a),
        "fs_hz": repr(fs),
        "loop_hz": repr(units.fs_hz),
        "velocity": velocity,
        **metadata,
    }
    return make_trace({**cols, **_valid_column(rec)}, meta, "recording")
