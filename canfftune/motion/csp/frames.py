"""From the frames of one CSP run to a recording, without any echo object.

A synchronous TPDO answers every SYNC once and CAN keeps the order of one identifier, so the
``k``-th frame of each TPDO answers the ``k``-th SYNC: a late frame is not a missing one. The
counts must agree (the tool's own SYNCs, received back, against each TPDO's frames), else the
run is refused. Each sample describes the instant of its SYNC (the drive's last loop tick at or
before it).

What each SYNC latched is known from the times of the tool's own frames: setpoint ``j`` went on
the wire before SYNC ``k`` and after SYNC ``k - 1``, or it did not (the host was late: the drive
held the last target, and caught up a cycle later). Such cycles, a SYNC that came late on the
wire (more than half a drive loop cycle off its grid, so the drive may have sampled another
tick) and the cycles without data are marked invalid (``valid`` = 0): never filled in silently.

The position demand recorded is the drive's own (position actual + following error actual,
0x60F4, where a TPDO carries it), or the latched setpoints aligned by the latency measured on
the run: the whole SYNC periods from the setpoint sequence, and the part of a period from the
fit of the actual position (stated in :class:`StreamStats`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...config.csp import CspConfig
from ...config.profile import Profile
from ...drive.recording import Recording
from ...drive.units import DriveUnits, FloatArray
from ...errors import DriveError
from .setup import Layout, Mapped
from .stream import Capture, StreamLog

NUMPY_TYPES = {
    "int8": "i1",
    "uint8": "u1",
    "int16": "<i2",
    "uint16": "<u2",
    "int32": "<i4",
    "uint32": "<u4",
    "real32": "<f4",
}
#: a SYNC further than this many drive loop cycles off its grid may have been sampled on
#: another tick: its sample is invalid
MAX_SYNC_OFFSET_CYCLES = 0.5


@dataclass(frozen=True)
class StreamStats:
    """What one CSP run saw on the bus (times in s).

    ``cycles``: SYNCs; ``sync_jitter_*_s``: |SYNC period - nominal| (p50, p99, max) on the
    wire; ``late_setpoints``: cycles whose setpoint missed its SYNC; ``late_syncs``: SYNCs off
    their grid; ``invalid``: samples marked invalid; ``latency_syncs``: setpoint-to-feedback
    latency [SYNC periods] and ``tracking_source`` where the recorded demand comes from."""

    label: str
    cycles: int
    cycle_hz: float
    sync_jitter_p50_s: float
    sync_jitter_p99_s: float
    sync_jitter_max_s: float
    late_setpoints: int
    late_setpoints_moving: int
    late_syncs: int
    invalid: int
    latency_syncs: float
    tracking_source: str
    own_frames: bool

    def as_dict(self) -> dict[str, Any]:
        """The fields, for JSON."""
        return dataclasses.asdict(self)


def offset_of(cfg: CspConfig, profile: Profile, objects: Sequence[str], name: str) -> int:
    """Byte offset of ``name`` in a PDO carrying ``objects``."""
    pos = 0
    for o in objects:
        if o == name:
            return pos
        pos += np.dtype(NUMPY_TYPES[cfg.ref(profile, o).type]).itemsize
    raise KeyError(name)


def _decode(
    cfg: CspConfig, profile: Profile, layout: Layout, frames: Sequence[bytes]
) -> dict[str, FloatArray]:
    dtype = np.dtype([(o, NUMPY_TYPES[cfg.ref(profile, o).type]) for o in layout.objects])
    raw = b"".join(f[: dtype.itemsize].ljust(dtype.itemsize, b"\0") for f in frames)
    arr = np.frombuffer(raw, dtype=dtype)
    return {o: arr[o].astype(np.float64) for o in layout.objects}


def _latched(rpdo_t: Sequence[float], sync_t: FloatArray) -> np.ndarray:
    """For each SYNC, the index of the last setpoint on the wire before it (-1: none)."""
    return np.searchsorted(np.asarray(rpdo_t, dtype=np.float64), sync_t, side="left") - 1


def _jitter(sync_t: FloatArray, period_s: float) -> tuple[float, float, float]:
    if sync_t.size < 3:
        return 0.0, 0.0, 0.0
    dev = np.abs(np.diff(sync_t) - period_s)
    return float(np.percentile(dev, 50)), float(np.percentile(dev, 99)), float(dev.max())


#: the drive's own demand may step from one SYNC to the next by this many counts more or less
#: than the setpoints it latched, plus this share of their step
DEMAND_TOLERANCE_COUNTS = 2.0
DEMAND_TOLERANCE_STEP = 0.1


def _off_setpoints(demand: FloatArray, expected: FloatArray, valid: np.ndarray) -> np.ndarray:
    """Samples at which the drive's own demand jumps against the setpoints it latched (shifted
    by the latency): its loop slipped a sub-cycle against the SYNC there, and that one sample
    mixes two instants (a following error from one, a position from the other). A slow drift
    of the phase is the drive's timing and stays valid."""
    r = np.diff(demand - expected, prepend=demand[0] - expected[0])
    tol = DEMAND_TOLERANCE_COUNTS + DEMAND_TOLERANCE_STEP * np.abs(
        np.diff(expected, prepend=expected[0])
    )
    jump = np.abs(r) > tol
    jump[0] = False
    return np.asarray(jump & valid)


def _grid_offsets(sync_t: FloatArray, slots: np.ndarray | None = None) -> FloatArray:
    """Each SYNC's offset from the straight line through all of them [s] (``slots``: their
    places on the grid, :func:`_slots`; None: one after the other)."""
    k = np.arange(sync_t.size, dtype=np.float64) if slots is None else slots.astype(np.float64)
    if sync_t.size < 2:
        return np.zeros_like(sync_t)
    fit = np.polyfit(k, sync_t, 1)
    return np.asarray(sync_t - np.polyval(fit, k))


def _slots(sync_t: FloatArray, period_s: float) -> np.ndarray:
    """The grid slot of each SYNC on the wire: a gap of about n periods (the producer skipped
    a deadline it woke too late for, :mod:`.deadline`) leaves n - 1 slots empty."""
    if sync_t.size < 2:
        return np.arange(sync_t.size)
    steps = np.maximum(np.rint(np.diff(sync_t) / period_s), 1).astype(np.int64)
    return np.concatenate([[0], np.cumsum(steps)])


def _fill_gaps(
    slots: np.ndarray,
    cols: dict[str, FloatArray],
    latched: np.ndarray,
    held: FloatArray,
    valid: np.ndarray,
) -> tuple[dict[str, FloatArray], np.ndarray, FloatArray, np.ndarray]:
    """The samples on the whole grid: an empty slot gets the straight line between its
    neighbours (the drive held on: the setpoint before), invalid, as the sample after it."""
    idx = np.arange(int(slots[-1]) + 1)
    before = np.searchsorted(slots, idx, side="right") - 1
    filled = {k: np.interp(idx, slots, v) for k, v in cols.items()}
    ok = np.zeros(idx.size, dtype=bool)
    ok[slots] = valid
    ok[slots[1:][np.diff(slots) > 1]] = False
    return filled, latched[before], held[before], ok


def _fractional_delay(
    targets: FloatArray, actual: FloatArray, whole: int, moving: np.ndarray
) -> float:
    """The part of a SYNC period by which the drive's demand trails the latched setpoints
    (0..1), least squares on the moving samples: demand = targets shifted by ``whole + f``."""
    shifted = np.roll(targets, whole)
    prev = np.roll(targets, whole + 1)
    d = (shifted - prev)[moving]
    r = (shifted - actual)[moving]
    if d.size == 0 or float(d @ d) == 0.0:
        return 0.0
    return float(np.clip((d @ r) / (d @ d), 0.0, 1.0))


@dataclass
class Assembler:
    """Builds the recording of one run (module docstring)."""

    cfg: CspConfig
    profile: Profile
    mapped: Mapped
    units: DriveUnits

    def _sync_times(self, cap: Capture, log: StreamLog) -> tuple[FloatArray, bool]:
        """The SYNCs of the move (the stream runs on while the drive is disabled: those later
        ones are not part of it) as the wire saw them, or as scheduled without own frames."""
        own = len(cap.sync_t) >= log.syncs and len(cap.rpdo_t) > 0
        if own:
            return np.asarray(cap.sync_t[: log.syncs], dtype=np.float64), True
        return np.asarray(log.t0 + np.arange(log.syncs) * log.period_s, dtype=np.float64), False

    def _counts(self, cap: Capture, n_sync: int, label: str) -> None:
        """Every TPDO answered every SYNC on the wire (own frames: exactly; else at least the
        move's)."""
        total = len(cap.sync_t) or n_sync
        for i, (frames, layout) in enumerate(zip(cap.tpdo, self.mapped.tpdos, strict=True)):
            if len(frames) != total:
                raise DriveError(
                    f"the {label}: TPDO{self.cfg.tpdos[i].number} (COB-ID 0x{layout.cob_id:03X})"
                    f" answered {len(frames)} of the run's {total} SYNCs: frames were lost on "
                    "the bus or in an adapter, or another node sends SYNC; the samples cannot "
                    "be attributed without guessing, so the run is refused; check the bus load "
                    "and the adapter"
                )

    def build(
        self, cap: Capture, log: StreamLog, targets: FloatArray, label: str
    ) -> tuple[Recording, StreamStats]:
        """The recording (drive units, at the SYNC rate, with ``valid``) and the stats."""
        cfg = self.cfg
        sync_t, own = self._sync_times(cap, log)
        n_sync = sync_t.size
        self._counts(cap, n_sync, label)
        cols: dict[str, FloatArray] = {}
        for frames, layout in zip(cap.tpdo, self.mapped.tpdos, strict=True):
            cols.update(_decode(cfg, self.profile, layout, [f for _, f in frames[:n_sync]]))
        rpdo_t = cap.rpdo_t if own else log.setpoint_t
        if log.lockstep:
            latched = np.minimum(np.arange(n_sync), targets.size - 1)
        else:
            latched = np.minimum(_latched(rpdo_t, sync_t), targets.size - 1)
        held = np.where(latched >= 0, targets[np.maximum(latched, 0)], targets[0])
        slots = _slots(sync_t, log.period_s) if own and not log.lockstep else np.arange(n_sync)
        valid, late, late_moving = self._validity(latched, held, sync_t, own, targets.size, slots)
        if slots.size and slots[-1] != slots.size - 1:  # SYNCs skipped: the grid kept
            cols, latched, held, valid = _fill_gaps(slots, cols, latched, held, valid)
        demand, latency, source = self._demand(cols, held, valid)
        if not source.startswith("setpoints"):
            valid = valid & ~_off_setpoints(demand, self._shifted(held, latency), valid)
        rec = dataclasses.replace(
            self._recording(cols, demand, valid), setpoint=np.asarray(latched, dtype=np.int64)
        )
        p50, p99, pmax = _jitter(sync_t, log.period_s)
        stats = StreamStats(
            label,
            valid.size,
            cfg.cycle_hz,
            p50,
            p99,
            pmax,
            late,
            late_moving,
            self._late_syncs(sync_t, slots) if own and not self.mapped.lockstep else 0,
            int(np.sum(~valid)),
            latency,
            source,
            own,
        )
        return rec, stats

    def _late_syncs(self, sync_t: FloatArray, slots: np.ndarray) -> int:
        """SYNCs off their grid slot, and the slots left empty."""
        off = int(np.sum(np.abs(_grid_offsets(sync_t, slots)) > self._sync_tolerance_s()))
        return off + (int(slots[-1]) + 1 - slots.size if slots.size else 0)

    def _sync_tolerance_s(self) -> float:
        return MAX_SYNC_OFFSET_CYCLES / self.profile.scaling.fs_hz

    def _validity(
        self,
        latched: np.ndarray,
        held: FloatArray,
        sync_t: FloatArray,
        own: bool,
        n: int,
        slots: np.ndarray,
    ) -> tuple[np.ndarray, int, int]:
        """Valid samples; late setpoints in all and while moving."""
        step = np.diff(latched, prepend=latched[0])
        pending = (latched >= 0) & (latched < n - 1)
        miss = pending & (step != 1)
        miss[0] = False
        miss |= np.concatenate(([False], miss[:-1]))  # the catch-up cycle after a miss
        bad = miss.copy()
        if own and not self.mapped.lockstep:  # a lockstep drive's SYNCs have no grid
            bad |= np.abs(_grid_offsets(sync_t, slots)) > self._sync_tolerance_s()
        moving = np.concatenate(([False], np.diff(held) != 0))
        moving |= np.roll(moving, -1)
        lag = pending & (step != 1)
        lag[0] = False  # the first sample has no step to miss
        return ~bad, int(np.sum(lag)), int(np.sum(lag & moving))

    def _demand(
        self, cols: dict[str, FloatArray], held: FloatArray, valid: np.ndarray
    ) -> tuple[FloatArray, float, str]:
        """The drive's demand at each sample, its latency [SYNC periods] and where it came
        from."""
        actual = cols["position_actual"]
        if "following_error_actual" in cols:
            demand = actual + cols["following_error_actual"]
            return demand, self._latency_of(held, demand, valid), "0x60F4 following error actual"
        if "position_demand_value" in cols:
            demand = cols["position_demand_value"]
            return demand, self._latency_of(held, demand, valid), "0x6062 position demand value"
        latency = (
            float(self.cfg.latency_cycles)
            if self.cfg.latency_cycles is not None
            else self._latency_of(held, actual, valid)
        )
        return self._shifted(held, latency), latency, f"setpoints aligned by {latency:.2f} SYNCs"

    @staticmethod
    def _shifted(held: FloatArray, latency: float) -> FloatArray:
        k = np.arange(held.size, dtype=np.float64)
        return np.interp(k - latency, k, held)

    def _latency_of(self, held: FloatArray, follower: FloatArray, valid: np.ndarray) -> float:
        """SYNC periods by which ``follower`` trails the latched setpoints ``held``: whole
        periods by the smallest error, then the fraction by least squares."""
        moving = valid & (np.abs(np.diff(held, prepend=held[0])) > 0)
        if not moving.any():
            return 0.0
        errs = [float(np.mean((np.roll(held, w) - follower)[moving] ** 2)) for w in range(5)]
        whole = int(np.argmin(errs))
        if whole > 0:
            whole -= 1  # the fraction is measured from the period before
        return whole + _fractional_delay(held, follower, whole, moving)

    def _recording(
        self, cols: dict[str, FloatArray], demand: FloatArray, valid: np.ndarray
    ) -> Recording:
        """Drive units: counts, counts/s, current counts."""
        cfg, units = self.cfg, self.units
        out: dict[str, FloatArray] = {
            "position_demand": demand,
            "position_actual": cols["position_actual"],
        }
        if cfg.current_source == "torque_actual":
            rated = self.mapped.rated_torque_nm or 0.0
            amps = cols["torque_actual"] / 1000.0 * rated / units.kt_nm_per_a
        else:
            amps = cols["current_actual"] / 1000.0 * (self.mapped.rated_current_a or 0.0)
        out["current_actual"] = units.current_counts(amps)
        if cfg.velocity_source == "velocity_actual":
            out["velocity_actual"] = cols["velocity_actual"]
        return Recording(cfg.cycle_hz, out, valid.astype(np.float64))
