"""The CiA 402 cyclic synchronous position (CSP) path: setpoints by RPDO on SYNC, capture by TPDO.

:class:`CspPath` is the :class:`~canfftune.motion.MotionPath` of a profile with ``[drive] motion =
"csp"`` (docs/csp.md). Per run it

1. (first run only) maps the PDOs of ``[csp]`` over SDO with canopen's PDO classes on the
   :class:`canopen.RemoteNode` (NMT Pre-Operational, mapping saved, NMT Operational), writes the
   SYNC period (0x60C2 or 0x1006), the SYNC counter overflow (0x1019) and reads the rated torque
   (0x6076) if torque is used;
2. samples the trajectory at ``csp.cycle_hz`` (cubic Hermite between the program's samples),
   switches to CSP (0x6060 = 8), enables the drive from disabled, and reads position actual p0;
3. per cycle k sends the RPDO(s) (target ``p0 + round(position[k])`` counts, and with
   ``feedforward = "torque_offset"`` the torque offset) and a SYNC (with counter
   ``k % overflow + 1`` if configured), then (``lockstep``) waits for the TPDOs or (``wall_clock``)
   for the next period;
4. disables the drive (no SYNC flows between runs) and returns a
   :class:`~canfftune.drive.Recording` at ``cycle_hz`` in drive units: position demand = what it
   sent [counts], position actual [counts], current actual [current counts; from 0x6077 through
   the profile's Kt] and, with ``velocity_source = "velocity_actual"``, velocity actual
   [counts/s] (else the trace's velocity is the central difference of position actual).

TPDO frames are attributed to cycles by the SYNC they followed, or exactly by the SYNC counter
the drive echoes (``csp.sync_echo``). A cycle without a frame is *missed*; a frame that arrives
after its cycle's window is *late* (and used if it can be attributed). Missed samples are refused
or interpolated as ``csp.gap`` says, after the move has been completed (stopping a CSP stream
mid-move would be a velocity step).

:class:`~canfftune.csp_drive.CspDrive` (built by :func:`~canfftune.csp_drive.make_drive`, both
re-exported here) is the Drive such a profile needs: it times traces at the capture rate and
holds the upstream controller's gains for ``feedforward = "torque_offset"``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import struct
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import can
import numpy as np
from canopen import objectdictionary as cod
from canopen.pdo import PDO, RPDO, TPDO, PdoMap
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError
from scipy.interpolate import CubicHermiteSpline

from .csp_config import CspConfig, PdoSpec, csp_config, period_value
from .csp_drive import CspDrive, make_drive
from .drive import Drive, Recording, cia402_state
from .errors import BusError, DriveError, DriveTimeout, ProfileError, SdoAbort
from .identify.gains import acceleration_unit_rad_s2, output_per_amp, velocity_unit_rad_s
from .identify.scurve import Trajectory
from .motion import Reporter
from .profile import ObjectRef

__all__ = ["CspDrive", "CspPath", "StreamStats", "make_drive"]

MODE_CSP = 8
_NUMPY = {
    "int8": "i1",
    "uint8": "u1",
    "int16": "<i2",
    "uint16": "<u2",
    "int32": "<i4",
    "uint32": "<u4",
    "real32": "<f4",
}
_OD_TYPES = {
    "int8": cod.INTEGER8,
    "uint8": cod.UNSIGNED8,
    "int16": cod.INTEGER16,
    "uint16": cod.UNSIGNED16,
    "int32": cod.INTEGER32,
    "uint32": cod.UNSIGNED32,
    "real32": cod.REAL32,
}
_MISSING_OBJECT = (0x06020000, 0x06090011)
#: TPDO entries that a gap holds at the last value received (the others are interpolated)
_HELD = ("statusword", "error_code", "modes_display", "sync_echo")


@dataclass(frozen=True)
class StreamStats:
    """What one CSP run saw on the bus."""

    label: str
    cycles: int
    cycle_hz: float
    #: (TPDO, cycle) pairs without a frame, after late frames were attributed
    missed: int
    #: frames that arrived after their cycle's window
    late: int
    #: samples filled by interpolation
    interpolated: int
    longest_gap: int

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _call(what: str, fn: Callable[[], Any]) -> Any:
    """canopen/python-can errors as canfftune errors."""
    try:
        return fn()
    except SdoAbortedError as err:
        raise SdoAbort(int(err.code), what) from err
    except SdoCommunicationError as err:
        raise DriveTimeout(f"no SDO answer on {what} ({err})") from err
    except can.CanError as err:
        raise BusError(f"CAN error on {what}: {err}") from err


def _add_od(od: cod.ObjectDictionary, entries: Mapping[str, ObjectRef]) -> None:
    """Describe the objects the PDOs carry in the RemoteNode's (otherwise empty) dictionary,
    for canopen's PDO classes."""
    for name, ref in entries.items():
        var = cod.ODVariable(name, ref.index, ref.subindex)
        var.data_type, var.access_type = _OD_TYPES[ref.type], "rw"
        if ref.subindex == 0:
            if ref.index not in od:
                od.add_object(var)
            continue
        if ref.index not in od:
            od.add_object(cod.ODRecord(name, ref.index))
        rec = od[ref.index]
        if isinstance(rec, cod.ODRecord) and ref.subindex not in rec:
            rec.add_member(var)


def _add_pdo_params(
    od: cod.ObjectDictionary, numbers: Sequence[int], com: int, mapping: int
) -> None:
    """Describe the communication and mapping parameters of PDOs ``numbers``."""
    for n in numbers:
        for index, subs in (
            (com + n - 1, ((1, cod.UNSIGNED32), (2, cod.UNSIGNED8))),
            (mapping + n - 1, ((0, cod.UNSIGNED8), *((s, cod.UNSIGNED32) for s in range(1, 9)))),
        ):
            if index in od:
                continue
            rec = cod.ODRecord(f"PDO parameter 0x{index:04X}", index)
            for sub, dtype in subs:
                var = cod.ODVariable(f"sub{sub}", index, sub)
                var.data_type, var.access_type = dtype, "rw"
                rec.add_member(var)
            od.add_object(rec)


class _Capture:
    """TPDO frames of one run by cycle; the notifier thread adds, the streaming thread waits."""

    def __init__(self, n_cycles: int, n_maps: int, echo: Mapping[int, int], overflow: int) -> None:
        self.cond = threading.Condition()
        self.cycle = -1
        self.frames: list[list[bytes | None]] = [[None] * n_cycles for _ in range(n_maps)]
        self.have = [0] * n_cycles
        self.n_maps = n_maps
        self.echo, self.overflow = echo, overflow
        self.late = 0

    def begin(self, k: int) -> None:
        with self.cond:
            self.cycle = k

    def on_frame(self, i: int, data: bytes) -> None:
        with self.cond:
            now = self.cycle
            k = now
            off = self.echo.get(i)
            if off is not None and len(data) > off:  # exact: the SYNC counter it answers
                k = now - (now % self.overflow + 1 - data[off]) % self.overflow
            if k < 0:
                return  # before this run
            if k < now:
                self.late += 1
            slot = self.frames[i]
            if slot[k] is None:
                self.have[k] += 1
            elif k == now:
                self.late += 1  # a second frame in this window: the first was a late one
            slot[k] = bytes(data)
            if self.have[now] == self.n_maps:
                self.cond.notify_all()

    def wait(self, k: int, timeout_s: float) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: self.have[k] == self.n_maps, timeout_s)


class CspPath:
    """Cyclic synchronous position over PDOs (module docstring).

    ``poll_s``, ``timeout_factor`` and ``timeout_margin_s`` (the arguments of ``make_path``) are
    unused: the stream sets the pace, ``csp.tpdo_timeout_s`` bounds each cycle.
    Every run starts from a just-enabled loop (``fresh`` or not). Raises ProfileError at
    construction for a profile this drive object cannot serve (see :class:`CspDrive`).
    """

    def __init__(
        self,
        drive: Drive,
        poll_s: float = 0.02,
        timeout_factor: float = 3.0,
        timeout_margin_s: float = 5.0,
    ) -> None:
        self.d = drive
        self.profile = drive.profile
        self.cfg: CspConfig = (
            drive.csp if isinstance(drive, CspDrive) else csp_config(drive.profile)
        )
        cfg, path = self.cfg, self.profile.path
        if cfg.feedforward == "torque_offset" and not isinstance(drive, CspDrive):
            raise ProfileError(
                path,
                "csp.feedforward",
                "= 'torque_offset': the tool keeps the "
                "gains for the upstream controller, which needs the drive built "
                "by canfftune.csp.make_drive",
            )
        self.stats: list[StreamStats] = []
        self.rated_torque_nm: float | None = None
        self._maps: list[PdoMap] = []
        self._rmaps: list[PdoMap] = []
        self._capture: _Capture | None = None
        self._configured = False

    # --- set-up -------------------------------------------------------------------------
    def _configure(self, ui: Reporter) -> None:
        if self._configured:
            return
        d, cfg, prof = self.d, self.cfg, self.profile
        node, net = d.node, d.node.network
        node_id = prof.drive.node_id
        ui.step(
            f"configuring {len(cfg.rpdos)} RPDO(s) and {len(cfg.tpdos)} TPDO(s) for cyclic "
            f"synchronous position at {cfg.cycle_hz:g} Hz"
        )
        try:
            modes = struct.unpack_from(
                "<I",
                d.upload(0x6502, 0, "reading the supported drive modes (0x6502)").ljust(4, b"\0"),
            )[0]
        except SdoAbort:
            modes = None  # not every drive has 0x6502: the mapping will tell
        if modes is not None and not modes & 0x80:
            raise DriveError(
                f"node {node_id} does not support cyclic synchronous position "
                f'(0x6502 = 0x{modes:08X}, bit 7 clear); use motion = "table" or '
                "another drive"
            )
        od = node.object_dictionary
        _add_od(
            od, {name: cfg.ref(prof, name) for s in (*cfg.rpdos, *cfg.tpdos) for name in s.objects}
        )
        numbers_r = sorted({1, 2, 3, 4} | {s.number for s in cfg.rpdos})
        numbers_t = sorted({1, 2, 3, 4} | {s.number for s in cfg.tpdos})
        _add_pdo_params(od, numbers_r, 0x1400, 0x1600)
        _add_pdo_params(od, numbers_t, 0x1800, 0x1A00)
        node.rpdo, node.tpdo = RPDO(node), TPDO(node)
        node.pdo = PDO(node, node.rpdo, node.tpdo)
        for p in (node.rpdo, node.tpdo, node.pdo):
            p.network = net
        _call("NMT pre-operational", lambda: self._nmt("PRE-OPERATIONAL"))
        used = {("r", s.number) for s in cfg.rpdos} | {("t", s.number) for s in cfg.tpdos}
        for kind, com, base in (("r", 0x1400, 0x200), ("t", 0x1800, 0x180)):
            for n in range(1, 5):  # other PDOs off: their frames would look like ours
                if (kind, n) not in used:
                    self._write_ignoring_missing(
                        com + n - 1,
                        1,
                        struct.pack("<I", 0x80000000 | (base + 0x100 * (n - 1) + node_id)),
                    )
        self._rmaps = [
            self._save(node.rpdo[s.number], s, s.can_id("rpdo", node_id), "RPDO") for s in cfg.rpdos
        ]
        self._maps = [
            self._save(node.tpdo[s.number], s, s.can_id("tpdo", node_id), "TPDO") for s in cfg.tpdos
        ]
        for i, m in enumerate(self._maps):
            m.add_callback(functools.partial(self._on_tpdo, i))
        self._write_sync_settings()
        if cfg.current_source == "torque_actual" or cfg.feedforward == "torque_offset":
            mnm = float(d.read("rated_torque"))
            if not mnm > 0:
                raise DriveError(
                    f"the drive reports a rated torque (0x6076) of {mnm:g} mN·m; "
                    "torque actual/offset need it > 0"
                )
            self.rated_torque_nm = mnm / 1000.0
        _call("NMT start", lambda: self._nmt("OPERATIONAL"))
        self._configured = True

    def _nmt(self, state: str) -> None:
        self.d.node.nmt.state = state

    def _write_ignoring_missing(self, index: int, sub: int, data: bytes) -> None:
        try:
            self.d.download(index, sub, data, f"writing 0x{index:04X}:{sub}")
        except SdoAbort as err:
            if err.code not in _MISSING_OBJECT:
                raise

    def _save(self, m: PdoMap, spec: PdoSpec, cob_id: int, kind: str) -> PdoMap:
        m.clear()
        for name in spec.objects:
            ref = self.cfg.ref(self.profile, name)
            m.add_variable(ref.index, ref.subindex)
        m.cob_id, m.trans_type, m.enabled, m.rtr_allowed = cob_id, 1, True, False
        what = (
            f"saving the {kind}{spec.number} mapping ({', '.join(spec.objects)}) at COB-ID "
            f"0x{cob_id:03X}"
        )
        for attempt in range(self.d.retries + 1):  # the same writes again: safe to repeat
            try:
                _call(what, m.save)
                break
            except DriveTimeout:
                if attempt == self.d.retries:
                    raise
        return m

    def _write_sync_settings(self) -> None:
        d, cfg = self.d, self.cfg
        period_s = 1.0 / cfg.cycle_hz
        if cfg.period_object == "communication_cycle_period":
            d.download(0x1006, 0, struct.pack("<I", 0), "writing 0x1006 = 0 (before 0x1019)")
        if cfg.sync_counter_overflow:
            d.download(
                0x1019,
                0,
                bytes([cfg.sync_counter_overflow]),
                f"writing the SYNC counter overflow 0x1019 = {cfg.sync_counter_overflow}",
            )
        else:
            self._write_ignoring_missing(0x1019, 0, b"\0")
        if cfg.sync_cob_id != 0x80:
            d.download(
                0x1005,
                0,
                struct.pack("<I", cfg.sync_cob_id),
                f"writing the SYNC COB-ID 0x1005 = 0x{cfg.sync_cob_id:03X}",
            )
        if cfg.period_object == "communication_cycle_period":
            us = int(round(period_s * 1e6))
            d.download(0x1006, 0, struct.pack("<I", us), f"writing 0x1006 = {us} µs")
        elif cfg.period_object == "interpolation_time_period":
            pv = period_value(period_s)
            assert pv is not None  # csp_config checked it
            value, index = pv
            what = f"writing the interpolation time period 0x60C2 = {value}e{index} s"
            d.download(0x60C2, 1, bytes([value]), what)
            d.download(0x60C2, 2, struct.pack("<b", index), what)

    def _on_tpdo(self, i: int, m: PdoMap) -> None:
        cap = self._capture
        if cap is not None:
            cap.on_frame(i, bytes(m.data))

    # --- one run ------------------------------------------------------------------------
    def _sample(self, traj: Trajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position [rad], velocity [rad/s], acceleration [rad/s²] at the capture rate."""
        hz = self.cfg.cycle_hz
        n = math.ceil(traj.duration_s * hz - 1e-9) + 1
        t = np.minimum(np.arange(n) / hz, traj.duration_s)
        if traj.fs_hz == hz or len(traj) < 2:
            idx = np.minimum(np.rint(t * traj.fs_hz).astype(int), len(traj) - 1)
            return traj.position_rad[idx], traj.velocity_rad_s[idx], traj.acceleration_rad_s2[idx]
        ts = traj.t_s
        pos = CubicHermiteSpline(ts, traj.position_rad, traj.velocity_rad_s)(t)
        vel = CubicHermiteSpline(ts, traj.velocity_rad_s, traj.acceleration_rad_s2)(t)
        return pos, vel, np.interp(t, ts, traj.acceleration_rad_s2)

    def _offsets(self, traj: Trajectory, n: int) -> np.ndarray | None:
        """Torque offsets [per mille of the rated torque] from the upstream gains, or None."""
        d = self.d
        gains = d.upstream_gains() if isinstance(d, CspDrive) else None
        if gains is None:
            return None
        sc = self.profile.scaling
        hz = self.cfg.cycle_hz
        t = np.minimum(np.arange(n) / hz + self.cfg.offset_lead_s, traj.duration_s)
        ts = traj.t_s
        w = np.interp(t, ts, traj.velocity_rad_s)
        a = np.interp(t, ts, traj.acceleration_rad_s2)
        out = (
            gains["kaff"] * a / acceleration_unit_rad_s2(sc.kaff_input, sc)
            + gains["kb"] * w / velocity_unit_rad_s(sc.kb_input, sc)
            + gains["kfff"] * np.sign(w)
            + gains["kc"]
        )
        assert self.rated_torque_nm is not None
        per_mille = np.rint(
            out / output_per_amp(sc) * sc.kt_nm_per_a / self.rated_torque_nm * 1000.0
        )
        if np.max(np.abs(per_mille)) > 32767:
            raise DriveError(
                f"the torque offset reaches {np.max(np.abs(per_mille)):.0f} per "
                "mille of the rated torque, beyond 0x60B2's int16"
            )
        return per_mille

    def _payloads(
        self, targets: np.ndarray, offsets: np.ndarray | None
    ) -> list[tuple[PdoMap, bytes, int]]:
        """Every cycle's data of each RPDO, as one buffer and the frame size."""
        out = []
        for spec, m in zip(self.cfg.rpdos, self._rmaps, strict=True):
            fields = [
                (name, _NUMPY[self.cfg.ref(self.profile, name).type]) for name in spec.objects
            ]
            arr = np.zeros(targets.size, dtype=fields)
            for name, _ in fields:
                arr[name] = (
                    targets
                    if name == "target_position"
                    else (offsets if offsets is not None else 0)
                )
            out.append((m, arr.tobytes(), arr.dtype.itemsize))
        return out

    def play(
        self,
        traj: Trajectory,
        channels: Sequence[str],
        label: str,
        ui: Reporter,
        fresh: bool = False,
    ) -> Recording:
        d, cfg = self.d, self.cfg
        self._configure(ui)
        pos, _, _ = self._sample(traj)
        n = pos.size
        counts = np.rint(pos * d.counts_per_rad())
        offsets = self._offsets(traj, n) if cfg.feedforward == "torque_offset" else None
        d.write("modes_of_operation", MODE_CSP)
        d.disable()  # every run starts from a just-enabled loop
        p0 = int(d.read("position_actual"))
        targets = p0 + counts
        if np.max(np.abs(targets)) >= 2**31:
            raise DriveError(f"the {label} leaves the int32 range of the target position")
        payloads = self._payloads(targets, offsets)
        ui.step(
            f"{label}: streaming {n} setpoints at {cfg.cycle_hz:g} Hz"
            + (" with torque offsets" if offsets is not None else "")
        )
        d.enable()
        cap = self._stream(payloads, n, label, ui)
        d.disable()
        rec = self._recording(cap, targets, channels, label)
        st = self.stats[-1]
        ui.step(
            f"{label}: {st.cycles} cycles, TPDO frames missed {st.missed}, late {st.late}, "
            f"interpolated {st.interpolated}"
        )
        return rec

    def _stream(
        self, payloads: list[tuple[PdoMap, bytes, int]], n: int, label: str, ui: Reporter
    ) -> _Capture:
        d, cfg = self.d, self.cfg
        net = d.node.network
        echo = {
            i: self._offset_of(spec, "sync_echo")
            for i, spec in enumerate(cfg.tpdos)
            if "sync_echo" in spec.objects
        }
        sw_map, sw_off = self._locate("statusword")
        ov = cfg.sync_counter_overflow
        syncs = [bytes([c % ov + 1]) for c in range(ov)] if ov else [b""]
        cap = _Capture(n, len(self._maps), echo, max(ov, 1))
        self._capture = cap
        lockstep = cfg.pacing == "lockstep"
        period_s, timeout_s = 1.0 / cfg.cycle_hz, cfg.tpdo_timeout_s
        cb = ui.progress(f"run {label}", n, "cycles")
        try:
            t0 = time.monotonic()
            for k in range(n):
                for m, buf, size in payloads:
                    m.data = bytearray(buf[k * size : (k + 1) * size])
                    m.transmit()
                cap.begin(k)
                net.send_message(cfg.sync_cob_id, syncs[k % len(syncs)])
                if lockstep:
                    cap.wait(k, timeout_s)
                    last = k
                else:
                    delay = t0 + (k + 1) * period_s - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    last = k - 1
                frame = cap.frames[sw_map][last] if last >= 0 else None
                if frame is not None:
                    self._check_state(struct.unpack_from("<H", frame, sw_off)[0], label)
                if k % 500 == 0:
                    cb(k, n)
            if not lockstep:
                cap.wait(n - 1, timeout_s)
            cb(n, n)
        finally:
            self._capture = None
            ui.end_progress()
        return cap

    def _check_state(self, statusword: int, label: str) -> None:
        if statusword & 0x6F != 0x27:
            st = cia402_state(statusword)
            code = self.d.error_code()
            raise DriveError(
                f"drive left Operation Enabled ({st}, error code 0x{code:04X}) "
                f"during the {label}; check the following-error window and the "
                "setpoints"
            )

    def _offset_of(self, spec: PdoSpec, name: str) -> int:
        pos = 0
        for o in spec.objects:
            if o == name:
                return pos
            pos += np.dtype(_NUMPY[self.cfg.ref(self.profile, o).type]).itemsize
        raise KeyError(name)

    def _locate(self, name: str) -> tuple[int, int]:
        for i, spec in enumerate(self.cfg.tpdos):
            if name in spec.objects:
                return i, self._offset_of(spec, name)
        raise KeyError(name)

    def _recording(
        self, cap: _Capture, targets: np.ndarray, channels: Sequence[str], label: str
    ) -> Recording:
        cfg, prof = self.cfg, self.profile
        n = targets.size
        cols: dict[str, np.ndarray] = {}
        missed = filled = longest = 0
        for i, spec in enumerate(cfg.tpdos):
            dtype = np.dtype([(o, _NUMPY[cfg.ref(prof, o).type]) for o in spec.objects])
            frames = cap.frames[i]
            ok = np.array([f is not None for f in frames])
            blank = bytes(dtype.itemsize)
            arr = np.frombuffer(
                b"".join(
                    f[: dtype.itemsize].ljust(dtype.itemsize, b"\0") if f is not None else blank
                    for f in frames
                ),
                dtype=dtype,
            )
            gaps = _runs(~ok)
            missed += int((~ok).sum())
            longest = max([longest, *(g for _, g in gaps)])
            if gaps and (cfg.gap == "refuse" or longest > cfg.max_gap_cycles):
                first = gaps[0][0]
                self.stats.append(StreamStats(label, n, cfg.cycle_hz, missed, cap.late, 0, longest))
                raise DriveError(
                    f"the {label}: TPDO{spec.number} missing in {int((~ok).sum())} of {n} "
                    f"cycles ({cap.late} frames late), longest gap {longest} cycles, first at "
                    f"cycle {first}; csp.gap = {cfg.gap!r}"
                    + (
                        f", max_gap_cycles = {cfg.max_gap_cycles}"
                        if cfg.gap == "interpolate"
                        else ""
                    )
                    + "; check the bus load and the drive's PDO timing"
                )
            idx = np.flatnonzero(ok)
            for o in spec.objects:
                col = arr[o].astype(np.float64)
                if gaps and idx.size:
                    if o in _HELD:  # a status is held, not interpolated
                        col = col[
                            idx[np.maximum(np.searchsorted(idx, np.arange(n), "right") - 1, 0)]
                        ]
                    else:
                        col[~ok] = np.interp(np.flatnonzero(~ok), idx, col[idx])
                cols[o] = col
            if gaps:
                filled += int((~ok).sum())
        self.stats.append(StreamStats(label, n, cfg.cycle_hz, missed, cap.late, filled, longest))
        if cfg.current_source == "torque_actual":
            assert self.rated_torque_nm is not None
            torque_nm = cols["torque_actual"] * self.rated_torque_nm / 1000.0
            cols["current_actual"] = (
                torque_nm / prof.scaling.kt_nm_per_a * prof.scaling.current_counts_per_a
            )
        cols["position_demand"] = targets.astype(np.float64)
        # velocity_source = "position": no velocity column, so the trace takes the central
        # difference of position actual at the capture rate (Drive.to_trace)
        recorded = ("position_demand", "position_actual", "current_actual") + (
            ("velocity_actual",) if cfg.velocity_source == "velocity_actual" else ()
        )
        wanted = [c for c in recorded if c in channels]
        return Recording(cfg.cycle_hz, {c: cols[c] for c in wanted})


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of each run of True."""
    if not mask.any():
        return []
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [(int(s), int(e - s)) for s, e in zip(starts, ends, strict=True)]
