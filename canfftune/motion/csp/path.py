"""The CiA 402 cyclic synchronous position (CSP) path: setpoints by RPDO on SYNC, capture by TPDO,
standard objects only (docs/csp.md).

:class:`CspPath` is the :class:`~canfftune.motion.path.MotionPath` of a profile with ``[drive]
motion = "csp"``. Before any motion (:meth:`CspPath.preflight`) it checks the bus budget of the
stream at the bus' bit rate and what the drive supports (:mod:`.setup`). Per run it

1. (first run only) maps the PDOs and writes the SYNC objects (:mod:`.setup`; every object it
   writes is named by :meth:`CspPath.settings`, backed up and restored by the run);
2. samples the trajectory at ``csp.cycle_hz`` (cubic Hermite between the program's samples),
   switches to CSP (0x6060 = 8, confirmed by 0x6061), enables the drive from disabled and reads
   position actual p0;
3. streams (:mod:`.stream`): the SYNC on absolute deadlines (or, with ``--sync external``, the
   SYNC of the machine's producer), setpoint ``p0 + round(position[j])`` counts (and the torque
   offset) right after SYNC ``j - 1``, the drive's alarms checked every cycle;
4. disables the drive and returns the recording at ``cycle_hz`` in drive units
   (:mod:`.frames`: attributed by count, invalid samples marked). A validation run (``fresh``)
   whose moving part had a late setpoint is repeated, up to ``csp.validation_attempts`` runs.

With ``feedforward = "torque_offset"`` the gains live in the tool
(:class:`~.upstream.UpstreamGains`).
"""

from __future__ import annotations

import contextlib
import functools
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.interpolate import CubicHermiteSpline

from ...bus.budget import cycle_budget
from ...bus.clock import MONOTONIC, Clock
from ...config.csp import CspConfig, csp_config
from ...config.objects import GAIN_NAMES, ObjectRef
from ...drive.cia402 import describe
from ...drive.drive import Drive
from ...drive.gains import DriveGains, GainStore
from ...drive.recording import Recording
from ...drive.settings import Setting, restore_settings
from ...drive.units import FloatArray
from ...errors import CanfftuneError, DriveError, SafetyLimitError
from ...identify.current_loop import CurrentLoop
from ...identify.refine import FeedforwardBasis
from ...planning.trajectory import Trajectory
from ..path import Guard, Move, Reporter, demand_rows
from .anchor import anchored_targets, held_position
from .attempts import spoilt, why_again
from .basis import period_basis, segment_basis
from .frames import NUMPY_TYPES, Assembler, StreamStats
from .live import field_check, live_checks
from .setup import MODE_CSP, CspSetup, Mapped, settings_refs
from .stream import (
    Capture,
    Pacing,
    StreamLog,
    Subscription,
    measure_pending,
    send_setpoint,
    stream_external,
    stream_lockstep,
    stream_priority,
    stream_wall_clock,
    wait_for_tpdos,
)
from .sync import (
    EXTERNAL_FIRST_SYNC_S,
    OwnSync,
    check_external_sync,
    external_sync,
    start_own_sync,
    watch_sync,
)
from .upstream import UpstreamGains, offset_basis, torque_offsets, upstream_names

#: how long the drive may take to show CSP in 0x6061 [s]
MODE_SWITCH_TIMEOUT_S = 0.5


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
        self.budget: dict[str, Any] | None = None
        store = DriveGains(drive)
        self.upstream = (
            UpstreamGains(store, upstream_names(self.profile.objects))
            if self.cfg.feedforward == "torque_offset"
            else None
        )
        self._gains: GainStore = self.upstream if self.upstream is not None else store
        self._subscription: Subscription | None = None
        self._own: OwnSync | None = None
        self._echo = True  # until the own SYNC's echo failed to come back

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

    def settings(self) -> Sequence[tuple[str, ObjectRef]]:
        """Every object a run writes (the PDOs, SYNC objects, 0x60C2, the mode)."""
        return settings_refs(self.cfg, self.profile.objects["modes_of_operation"])

    def preflight(self, bitrate_bit_s: int | None, ui: Reporter) -> None:
        """Before any motion, reading only: the stream's worst-case bus load at the bit rate
        (``bitrate_bit_s``, else ``csp.bitrate_bit_s``, else 1 Mbit/s, said so) and what the
        drive supports (mode 8, the lockstep declaration, scaling and polarity)."""
        cfg = self.cfg
        rate = bitrate_bit_s or cfg.bitrate_bit_s
        basis = "" if rate else " (bit rate not given: assumed)"
        b = cycle_budget(
            cfg.frame_bytes(self.profile), cfg.cycle_hz, rate or 1_000_000, cfg.max_bus_load
        )
        self.budget = b.as_dict()
        ui.step(
            f"bus budget: {b.bits_per_cycle} bits per cycle (worst case) at {cfg.cycle_hz:g} Hz"
            f" = {100 * b.load:.1f} % of {b.bitrate_bit_s / 1000:g} kbit/s{basis}"
        )
        if not b.fits:
            best = b.max_cycle_hz_dividing(self.profile.scaling.fs_hz)
            hint = (
                f"the highest cycle rate that fits is {best:g} Hz (csp.cycle_hz)"
                if best is not None
                else "no cycle rate fits: map fewer objects"
            )
            raise SafetyLimitError(
                f"the CSP stream needs {100 * b.load:.0f} % of the {b.bitrate_bit_s} bit/s bus "
                f"at {cfg.cycle_hz:g} Hz (limit {100 * cfg.max_bus_load:.0f} %, so SDO, EMCY "
                f"and heartbeat still get through); {hint}"
            )
        check_external_sync(cfg, external_sync(self.d))
        if external_sync(self.d) is not None:
            ui.step("SYNC: the machine's producer (--sync external); the tool sends none")
        CspSetup(self.d, cfg).check()

    def stop(self) -> None:
        """Take the capture off the network (nothing streams between runs)."""
        if self._subscription is not None:
            self._subscription.close()
            self._subscription = None

    def restore(self, settings: Sequence[Setting]) -> list[str]:
        """Stop the run's SYNC and write ``settings`` (taken before the run) back; the drive is
        left in NMT Pre-Operational (its state after power-on: the PDO mapping is restored
        there); what could not be written, as text."""
        self.stop()
        if self._own is not None:
            self._own.stop()
            self._own = None
        return restore_settings(self.d, settings)

    def _own_sync(self) -> None:
        """Start the run's SYNC once, before its first move (:mod:`.sync`)."""
        if self._own is None and self._echo:
            cfg = self.cfg
            net = self.d.node.network
            self._own = start_own_sync(net, cfg.sync_cob_id, 1.0 / cfg.cycle_hz, self.clock)
            self._echo = self._own is not None

    def _setup(self, ui: Reporter) -> Mapped:
        if self._mapped is None:
            self._mapped = CspSetup(self.d, self.cfg).run(ui)
        return self._mapped

    def feedforward_basis(
        self, traj: Trajectory, lead_s: float, loop: CurrentLoop
    ) -> FeedforwardBasis:
        """The feedforward's basis sampled like this path's recording (one sample per SYNC), as
        :mod:`.basis` says: gains kept upstream as torque offsets, each the mean over its SYNC
        period :meth:`_offset_lead` ahead (:func:`~.upstream.offset_basis`); the drive's own
        gains on its linearly interpolated demand (:func:`~.basis.segment_basis`; ``lead_s`` does
        not reach them); each held over the period that ends at its sample, through the current
        loop, the timing within the cycle left free; see
        :meth:`~canfftune.motion.path.AppliesFeedforward.feedforward_basis`."""
        hz = self.cfg.cycle_hz
        t = self._times(traj)
        nominal = demand_rows(
            np.interp(t, traj.t_s, traj.acceleration_rad_s2),
            np.interp(t, traj.t_s, traj.velocity_rad_s),
        )
        held = segment_basis(self._sample(traj), hz)
        upstream = self.upstream.names if self.upstream is not None else ()
        cols = [k for k, name in enumerate(GAIN_NAMES) if name in upstream]
        if cols:
            held[:, cols] = offset_basis(traj, t.size, hz, self._offset_lead())[:, cols]
        return period_basis(nominal, held, hz, loop)

    # --- one run ------------------------------------------------------------------------
    def _times(self, traj: Trajectory) -> FloatArray:
        """The setpoints' times [s] from the start of ``traj``: one per SYNC at the capture
        rate, the last at its end."""
        hz = self.cfg.cycle_hz
        n = math.ceil(traj.duration_s * hz - 1e-9) + 1
        return np.asarray(np.minimum(np.arange(n) / hz, traj.duration_s))

    def _sample(self, traj: Trajectory) -> FloatArray:
        """Position [rad] at the capture rate."""
        hz = self.cfg.cycle_hz
        t = self._times(traj)
        if traj.fs_hz == hz or len(traj) < 2:
            idx = np.minimum(np.rint(t * traj.fs_hz).astype(int), len(traj) - 1)
            return np.asarray(traj.position_rad[idx])
        return np.asarray(CubicHermiteSpline(traj.t_s, traj.position_rad, traj.velocity_rad_s)(t))

    def _offsets(self, traj: Trajectory, n: int, mapped: Mapped) -> FloatArray | None:
        """Torque offsets [per mille of the rated torque] from the upstream gains, or None."""
        gains = self.upstream.current() if self.upstream is not None else None
        if gains is None or mapped.rated_torque_nm is None:
            return None
        return torque_offsets(
            gains, traj, n, self.cfg.cycle_hz, self._offset_lead(), self.d.units,
            mapped.rated_torque_nm,
        )  # fmt: skip

    def _offset_lead(self) -> float:
        """How far ahead [s] the torque offsets take the trajectory: ``csp.offset_lead_s``, else
        the profile's current-loop time constant."""
        lead = self.cfg.offset_lead_s
        return self.profile.scaling.current_loop_tau_s if lead is None else lead

    def _payloads(
        self, targets: FloatArray, offsets: FloatArray | None, mapped: Mapped
    ) -> list[tuple[int, bytes, int]]:
        """Every cycle's data of each RPDO: its COB-ID, one buffer, and the frame size."""
        out = []
        for layout in mapped.rpdos:
            fields = [
                (name, NUMPY_TYPES[self.cfg.ref(self.profile, name).type])
                for name in layout.objects
            ]
            arr = np.zeros(targets.size, dtype=fields)
            for name, _ in fields:
                arr[name] = (
                    targets
                    if name == "target_position"
                    else (offsets if offsets is not None else 0)
                )
            out.append((layout.cob_id, arr.tobytes(), arr.dtype.itemsize))
        return out

    def play(self, move: Move, ui: Reporter) -> Recording:
        """Set up (once), stream the move from where the axis stands, record (module
        docstring); a validation run with a late setpoint while moving is repeated."""
        again = move.fresh or move.max_invalid_share is not None
        attempts = self.cfg.validation_attempts if again else 1
        best: tuple[Recording, StreamStats] | None = None
        for attempt in range(1, attempts + 1):
            rec, st = self._play_once(move, ui)
            if best is None or spoilt(move, st) < spoilt(move, best[1]):
                best = (rec, st)
            why = why_again(move, st)
            if why is None:
                break
            if attempt < attempts:
                ui.step(f"{move.label}: {why}; repeating the move ({attempt + 1} of {attempts})")
        if best is None:  # attempts >= 1
            raise DriveError(f"the {move.label} was not run")
        self.runs.append(best[1])
        return best[0]

    def _play_once(self, move: Move, ui: Reporter) -> tuple[Recording, StreamStats]:
        d, cfg = self.d, self.cfg
        traj, label = move.traj, move.label
        mapped = self._setup(ui)
        counts = np.rint(d.units.position_counts(self._sample(traj)))
        n = counts.size
        offsets = self._offsets(traj, n, mapped) if cfg.feedforward == "torque_offset" else None
        self._mode_csp()
        d.disable()  # every run starts from a just-enabled loop
        targets = int(d.read("position_actual")) + counts
        if np.max(np.abs(targets)) >= 2**31:
            raise DriveError(f"the {label} leaves the int32 range of the target position")
        payloads = self._payloads(targets, offsets, mapped)
        ui.step(
            f"{label}: streaming {n} setpoints at {cfg.cycle_hz:g} Hz"
            + (" with torque offsets" if offsets is not None else "")
        )
        ext = external_sync(d)
        net = d.node.network
        if not mapped.lockstep:
            send_setpoint(net, payloads, 0)  # what every SYNC latches until the move starts
        if ext is None and not mapped.lockstep:
            self._own_sync()
        gated = ext is not None or self._own is not None
        capture = self._capture(mapped, label, gated, move.guard)
        measure_pending(net)
        d.enable()
        log = StreamLog(1.0 / cfg.cycle_hz if ext is None else ext.period_s)
        try:
            if offsets is not None and not mapped.lockstep:
                targets, payloads = self._anchored(targets, payloads, offsets, mapped, log.period_s)
            self._stream(payloads, n, capture, label, ui, mapped, log)
        except BaseException as err:
            # the drive holds the last target it latched; disabled while the SYNC still flows,
            # after a quick stop where a limit was crossed (the drive brakes on its ramp)
            if isinstance(err, SafetyLimitError):
                with contextlib.suppress(CanfftuneError):  # a failed quick stop still disables
                    d.stop_quickly()
            with contextlib.suppress(CanfftuneError):
                d.disable()
            log.stop_sync()
            raise
        if gated:
            capture.end_after(log.syncs)
        try:
            d.disable()  # while the SYNC still flows: a SYNC-monitoring drive never misses one
        finally:
            log.stop_sync()
        syncs = log.syncs if gated else len(capture.sync_t) or log.syncs
        wait_for_tpdos(capture, syncs, self.clock, self.cfg.tpdo_timeout_s)
        self.stop()
        rec, st = Assembler(cfg, self.profile, mapped, d.units).build(capture, log, targets, label)
        ui.step(
            f"{label}: {st.cycles} cycles, SYNC period jitter p50/p99/max "
            f"{st.sync_jitter_p50_s * 1e6:.0f}/{st.sync_jitter_p99_s * 1e6:.0f}/"
            f"{st.sync_jitter_max_s * 1e6:.0f} µs, late setpoints {st.late_setpoints}, invalid "
            f"samples {st.invalid}; tracking from {st.tracking_source}"
        )
        return rec, st

    def _anchored(
        self,
        targets: FloatArray,
        payloads: list[tuple[int, bytes, int]],
        offsets: FloatArray,
        mapped: Mapped,
        period_s: float,
    ) -> tuple[FloatArray, list[tuple[int, bytes, int]]]:
        """The targets (and their ``payloads``) moved to where the just-enabled axis holds its
        first target, sent again now (a drive may forget RPDO data received before the enable,
        as ours does) (:mod:`.anchor`)."""
        send_setpoint(self.d.node.network, payloads, 0)
        shift = held_position(self.d, self.clock, period_s) - int(targets[0])
        targets = anchored_targets(targets, shift, self.cfg.cycle_hz)
        return targets, self._payloads(targets, offsets, mapped)

    def _mode_csp(self) -> None:
        """0x6060 = 8, then wait until 0x6061 shows it."""
        d, clock = self.d, self.clock
        d.write("modes_of_operation", MODE_CSP)
        if not d.has("modes_display"):
            return
        deadline = clock.now() + MODE_SWITCH_TIMEOUT_S
        while (shown := int(d.read("modes_display"))) != MODE_CSP:
            if clock.now() > deadline:
                raise DriveError(
                    f"the drive shows mode {shown} (0x6061) {MODE_SWITCH_TIMEOUT_S:g} s after "
                    "0x6060 = 8 (cyclic synchronous position): it did not switch"
                )
            clock.sleep_until(clock.now() + 0.002)

    def _capture(self, mapped: Mapped, label: str, external: bool, guard: Guard) -> Capture:
        """A capture of this run's frames with the live checks (the state, ``guard``: :mod:`.live`),
        subscribed to the network (``external``: closed until the stream opens it, the SYNC
        flows already)."""
        cfg, prof = self.cfg, self.profile
        state = field_check(
            cfg, prof, mapped, "statusword", lambda word: self._state_failure(int(word), label)
        )
        if state is None:
            raise DriveError("no TPDO carries the statusword (0x6041): the CSP set-up maps it")
        checks = [state, *live_checks(cfg, prof, mapped, guard, label)]
        cap = Capture(len(mapped.tpdos), checks, closed=external)
        sub = Subscription(self.d.node.network)
        sub.add(cfg.sync_cob_id, cap.on_sync)
        sub.add(mapped.rpdos[0].cob_id, cap.on_rpdo)
        for i, t in enumerate(mapped.tpdos):
            sub.add(t.cob_id, functools.partial(_tpdo_frame, cap, i))
        self._subscription = sub
        return cap

    def _stream(
        self,
        payloads: list[tuple[int, bytes, int]],
        n: int,
        capture: Capture,
        label: str,
        ui: Reporter,
        mapped: Mapped,
        log: StreamLog,
    ) -> None:
        pace = Pacing(self.clock, ui.progress(f"run {label}", n, "cycles"), self.d.check_alarms)
        net = self.d.node.network
        ext = external_sync(self.d)
        try:
            with stream_priority(self.clock):
                if ext is not None:
                    seen, sub = watch_sync(net, ext.cob_id, ext.period_s, self.clock)
                    try:
                        stream_external(
                            net, seen, payloads, n, capture, pace, log, EXTERNAL_FIRST_SYNC_S
                        )
                    finally:
                        sub.close()
                elif self._own is not None:
                    stream_external(
                        net, self._own.seen, payloads, n, capture, pace, log, EXTERNAL_FIRST_SYNC_S
                    )
                else:
                    run = stream_lockstep if mapped.lockstep else stream_wall_clock
                    run(net, self.cfg, payloads, n, capture, pace, log)
        finally:
            ui.end_progress()

    def _state_failure(self, statusword: int, label: str) -> str | None:
        if statusword & 0x6F == 0x27:
            return None
        return (
            f"drive left Operation Enabled ({describe(statusword)}) during the {label}: see "
            "its error code"
        )


def _tpdo_frame(cap: Capture, i: int, can_id: int, data: bytearray, timestamp: float) -> None:
    cap.on_tpdo(i, bytes(data), timestamp)
