"""The CiA 402 cyclic synchronous position (CSP) path: setpoints by RPDO on SYNC, capture by TPDO.

:class:`CspPath` is the :class:`~canfftune.motion.path.MotionPath` of a profile with ``[drive]
motion = "csp"`` (docs/csp.md). Per run it

1. (first run only) maps the PDOs of ``[csp]`` (:mod:`.setup`: NMT Pre-Operational, mapping
   saved, SYNC period and counter, rated torque, NMT Operational);
2. samples the trajectory at ``csp.cycle_hz`` (cubic Hermite between the program's samples),
   switches to CSP (0x6060 = 8), enables the drive from disabled, and reads position actual p0;
3. streams (:mod:`.stream`): per cycle k the RPDO(s) (target ``p0 + round(position[k])``
   counts, and with ``feedforward = "torque_offset"`` the torque offset) and a SYNC;
4. disables the drive (no SYNC flows between runs) and returns the recording at ``cycle_hz``
   in drive units (:mod:`.frames`): position demand = what it sent [counts], position actual
   [counts], current actual [current counts; from 0x6077 through the profile's Kt] and, with
   ``velocity_source = "velocity_actual"``, velocity actual [counts/s].

A cycle without a frame is *missed*; a frame that arrives after its cycle's window is *late*
(and used if it can be attributed). Missed samples are refused or interpolated as ``csp.gap``
says, after the move has been completed (stopping a CSP stream mid-move would be a velocity
step). With ``feedforward = "torque_offset"`` the gains live in the tool
(:class:`~.upstream.UpstreamGains`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from canopen.pdo import PdoMap
from scipy.interpolate import CubicHermiteSpline

from ...bus.clock import MONOTONIC, Clock
from ...config.csp import CspConfig, csp_config
from ...drive.cia402 import describe
from ...drive.drive import Drive
from ...drive.gains import DriveGains, GainStore
from ...drive.recording import Recording
from ...drive.units import FloatArray
from ...errors import DriveError
from ...planning.trajectory import Trajectory
from ..path import Move, Reporter
from .frames import NUMPY_TYPES, Assembler, StreamStats, offset_of
from .setup import MODE_CSP, CspSetup, Mapped
from .stream import Capture, Payload, Watch, stream
from .upstream import UpstreamGains, torque_offsets, upstream_names


class CspPath:
    """Cyclic synchronous position over PDOs (module docstring); waits with ``clock``. Every
    run starts from a just-enabled loop (``fresh`` or not)."""

    def __init__(self, drive: Drive, clock: Clock = MONOTONIC) -> None:
        self.d = drive
        self.profile = drive.profile
        self.cfg: CspConfig = csp_config(drive.profile)
        self.clock = clock
        self.runs: list[StreamStats] = []
        self._mapped: Mapped | None = None
        self._capture: Capture | None = None
        store = DriveGains(drive)
        self.upstream = (
            UpstreamGains(store, upstream_names(self.profile.objects))
            if self.cfg.feedforward == "torque_offset"
            else None
        )
        self._gains: GainStore = self.upstream if self.upstream is not None else store

    @property
    def gains(self) -> GainStore:
        """The drive's gain objects; with torque offsets, those the tool keeps upstream too."""
        return self._gains

    @property
    def rated_torque_nm(self) -> float | None:
        """The drive's rated torque [N·m] (0x6076), once read at the first run."""
        return self._mapped.rated_torque_nm if self._mapped is not None else None

    def stats(self) -> Sequence[Mapping[str, Any]]:
        """The :class:`StreamStats` of each run so far, as dicts."""
        return [s.as_dict() for s in self.runs]

    def stop(self) -> None:
        """Nothing streams between runs (each run ends disabled): nothing to stop."""

    def _on_tpdo(self, i: int, m: PdoMap) -> None:
        cap = self._capture
        if cap is not None:
            cap.on_frame(i, bytes(m.data))

    def _setup(self, ui: Reporter) -> Mapped:
        if self._mapped is None:
            self._mapped = CspSetup(self.d, self.cfg).run(ui, self._on_tpdo)
        return self._mapped

    # --- one run ------------------------------------------------------------------------
    def _sample(self, traj: Trajectory) -> FloatArray:
        """Position [rad] at the capture rate."""
        hz = self.cfg.cycle_hz
        n = math.ceil(traj.duration_s * hz - 1e-9) + 1
        t = np.minimum(np.arange(n) / hz, traj.duration_s)
        if traj.fs_hz == hz or len(traj) < 2:
            idx = np.minimum(np.rint(t * traj.fs_hz).astype(int), len(traj) - 1)
            return np.asarray(traj.position_rad[idx])
        return np.asarray(CubicHermiteSpline(traj.t_s, traj.position_rad, traj.velocity_rad_s)(t))

    def _offsets(self, traj: Trajectory, n: int, mapped: Mapped) -> FloatArray | None:
        """Torque offsets [per mille of the rated torque] from the upstream gains, or None."""
        gains = self.upstream.current() if self.upstream is not None else None
        if gains is None or mapped.rated_torque_nm is None:
            return None
        cfg = self.cfg
        return torque_offsets(
            gains, traj, n, cfg.cycle_hz, cfg.offset_lead_s, self.d.units, mapped.rated_torque_nm
        )

    def _payloads(
        self, targets: FloatArray, offsets: FloatArray | None, mapped: Mapped
    ) -> list[Payload]:
        """Every cycle's data of each RPDO, as one buffer and the frame size."""
        out = []
        for spec, m in zip(self.cfg.rpdos, mapped.rpdos, strict=True):
            fields = [
                (name, NUMPY_TYPES[self.cfg.ref(self.profile, name).type]) for name in spec.objects
            ]
            arr = np.zeros(targets.size, dtype=fields)
            for name, _ in fields:
                arr[name] = (
                    targets
                    if name == "target_position"
                    else (offsets if offsets is not None else 0)
                )
            out.append(Payload(m, arr.tobytes(), arr.dtype.itemsize))
        return out

    def play(self, move: Move, ui: Reporter) -> Recording:
        """Set up (once), stream the move from where the axis stands, record (module docstring;
        every run starts from a just-enabled loop, ``fresh`` or not)."""
        d, cfg = self.d, self.cfg
        traj, channels, label = move.traj, move.channels, move.label
        mapped = self._setup(ui)
        pos = self._sample(traj)
        n = pos.size
        counts = np.rint(d.units.position_counts(pos))
        offsets = self._offsets(traj, n, mapped) if cfg.feedforward == "torque_offset" else None
        d.write("modes_of_operation", MODE_CSP)
        d.disable()  # every run starts from a just-enabled loop
        p0 = int(d.read("position_actual"))
        targets = p0 + counts
        if np.max(np.abs(targets)) >= 2**31:
            raise DriveError(f"the {label} leaves the int32 range of the target position")
        payloads = self._payloads(targets, offsets, mapped)
        ui.step(
            f"{label}: streaming {n} setpoints at {cfg.cycle_hz:g} Hz"
            + (" with torque offsets" if offsets is not None else "")
        )
        d.enable()
        cap = self._stream(payloads, n, label, ui, mapped)
        d.disable()
        rec = Assembler(cfg, self.profile, self.runs).recording(
            cap, targets, channels, label, d.units, mapped.rated_torque_nm
        )
        st = self.runs[-1]
        ui.step(
            f"{label}: {st.cycles} cycles, TPDO frames missed {st.missed}, late {st.late}, "
            f"interpolated {st.interpolated}"
        )
        return rec

    def _stream(
        self, payloads: list[Payload], n: int, label: str, ui: Reporter, mapped: Mapped
    ) -> Capture:
        cfg, prof = self.cfg, self.profile
        echo = {
            i: offset_of(cfg, prof, spec, "sync_echo")
            for i, spec in enumerate(cfg.tpdos)
            if "sync_echo" in spec.objects
        }
        sw_tpdo = next(i for i, s in enumerate(cfg.tpdos) if "statusword" in s.objects)
        watch = Watch(
            sw_tpdo,
            offset_of(cfg, prof, cfg.tpdos[sw_tpdo], "statusword"),
            lambda sw: self._check_state(sw, label),
        )
        ov = cfg.sync_counter_overflow
        cap = Capture(n, len(mapped.tpdos), echo, max(ov, 1))
        self._capture = cap
        cb = ui.progress(f"run {label}", n, "cycles")
        try:
            net = self.d.node.network
            stream(cfg, net.send_message, payloads, cap, watch, self.clock, cb)
        finally:
            self._capture = None
            ui.end_progress()
        return cap

    def _check_state(self, statusword: int, label: str) -> None:
        if statusword & 0x6F != 0x27:
            code = self.d.error_code()
            raise DriveError(
                f"drive left Operation Enabled ({describe(statusword)}, error code "
                f"0x{code:04X}) during the {label}; check the following-error window and the "
                "setpoints"
            )
