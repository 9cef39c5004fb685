"""From the TPDO frames of one CSP run to a recording: decode, count missed and late frames,
refuse or fill gaps (``csp.gap``), convert torque actual to current counts."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...config.csp import CspConfig, PdoSpec
from ...config.objects import RecorderChannel
from ...config.profile import Profile
from ...drive.recording import Recording
from ...drive.units import DriveUnits, FloatArray
from ...errors import DriveError
from .stream import Capture

NUMPY_TYPES = {
    "int8": "i1",
    "uint8": "u1",
    "int16": "<i2",
    "uint16": "<u2",
    "int32": "<i4",
    "uint32": "<u4",
    "real32": "<f4",
}
#: TPDO entries that a gap holds at the last value received (the others are interpolated)
_HELD = ("statusword", "error_code", "modes_display", "sync_echo")


@dataclass(frozen=True)
class StreamStats:
    """What one CSP run saw on the bus: cycles at ``cycle_hz`` [Hz]; (TPDO, cycle) pairs
    without a frame after late frames were attributed; frames after their cycle's window;
    samples filled by interpolation; the longest gap [cycles]."""

    label: str
    cycles: int
    cycle_hz: float
    missed: int
    late: int
    interpolated: int
    longest_gap: int

    def as_dict(self) -> dict[str, Any]:
        """The fields, for JSON."""
        return dataclasses.asdict(self)


def runs_of(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of each run of True."""
    if not mask.any():
        return []
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [(int(s), int(e - s)) for s, e in zip(starts, ends, strict=True)]


def offset_of(cfg: CspConfig, profile: Profile, spec: PdoSpec, name: str) -> int:
    """Byte offset of ``name`` in the PDO ``spec``."""
    pos = 0
    for o in spec.objects:
        if o == name:
            return pos
        pos += np.dtype(NUMPY_TYPES[cfg.ref(profile, o).type]).itemsize
    raise KeyError(name)


def _fill(col: FloatArray, ok: np.ndarray, held: bool) -> FloatArray:
    """A column with its missing samples held (a status) or interpolated."""
    idx = np.flatnonzero(ok)
    if held:
        n = col.size
        return col[idx[np.maximum(np.searchsorted(idx, np.arange(n), "right") - 1, 0)]]
    col[~ok] = np.interp(np.flatnonzero(~ok), idx, col[idx])
    return col


class Assembler:
    """Builds the recording of one run, appending its :class:`StreamStats` to ``stats``."""

    def __init__(self, cfg: CspConfig, profile: Profile, stats: list[StreamStats]) -> None:
        self.cfg, self.profile, self.stats = cfg, profile, stats

    def _decode(self, i: int, spec: PdoSpec, cap: Capture) -> tuple[np.ndarray, np.ndarray]:
        """TPDO ``i``'s frames as a structured array, and which cycles had one."""
        dtype = np.dtype(
            [(o, NUMPY_TYPES[self.cfg.ref(self.profile, o).type]) for o in spec.objects]
        )
        frames = cap.frames[i]
        ok = np.array([f is not None for f in frames])
        blank = bytes(dtype.itemsize)
        data = b"".join(
            f[: dtype.itemsize].ljust(dtype.itemsize, b"\0") if f is not None else blank
            for f in frames
        )
        return np.frombuffer(data, dtype=dtype), ok

    def _refuse(
        self,
        spec: PdoSpec,
        ok: np.ndarray,
        gaps: list[tuple[int, int]],
        cap: Capture,
        label: str,
        missed: int,
        longest: int,
    ) -> DriveError:
        cfg, n = self.cfg, ok.size
        self.stats.append(StreamStats(label, n, cfg.cycle_hz, missed, cap.late, 0, longest))
        extra = f", max_gap_cycles = {cfg.max_gap_cycles}" if cfg.gap == "interpolate" else ""
        return DriveError(
            f"the {label}: TPDO{spec.number} missing in {int((~ok).sum())} of {n} "
            f"cycles ({cap.late} frames late), longest gap {longest} cycles, first at "
            f"cycle {gaps[0][0]}; csp.gap = {cfg.gap!r}{extra}"
            "; check the bus load and the drive's PDO timing"
        )

    def recording(
        self,
        cap: Capture,
        targets: FloatArray,
        channels: Sequence[RecorderChannel],
        label: str,
        units: DriveUnits,
        rated_torque_nm: float | None,
    ) -> Recording:
        """The run's recording at the capture rate (drive units; see the module docstring)."""
        cfg = self.cfg
        n = targets.size
        cols: dict[str, FloatArray] = {}
        missed = filled = longest = 0
        for i, spec in enumerate(cfg.tpdos):
            arr, ok = self._decode(i, spec, cap)
            gaps = runs_of(~ok)
            missed += int((~ok).sum())
            longest = max([longest, *(g for _, g in gaps)])
            if gaps and (cfg.gap == "refuse" or longest > cfg.max_gap_cycles):
                raise self._refuse(spec, ok, gaps, cap, label, missed, longest)
            for o in spec.objects:
                col = arr[o].astype(np.float64)
                cols[o] = _fill(col, ok, o in _HELD) if gaps and ok.any() else col
            if gaps:
                filled += int((~ok).sum())
        self.stats.append(StreamStats(label, n, cfg.cycle_hz, missed, cap.late, filled, longest))
        if cfg.current_source == "torque_actual":
            if rated_torque_nm is None:
                raise DriveError("torque actual needs the rated torque (0x6076), not read")
            torque_nm = cols["torque_actual"] * rated_torque_nm / 1000.0
            cols["current_actual"] = units.current_counts(torque_nm / units.kt_nm_per_a)
        cols["position_demand"] = targets.astype(np.float64)
        # velocity_source = "position": no velocity column, so the trace takes the central
        # difference of position actual at the capture rate (drive.recording.to_trace)
        recorded = ("position_demand", "position_actual", "current_actual") + (
            ("velocity_actual",) if cfg.velocity_source == "velocity_actual" else ()
        )
        wanted = [c for c in recorded if c in channels]
        return Recording(cfg.cycle_hz, {c: cols[c] for c in wanted})
