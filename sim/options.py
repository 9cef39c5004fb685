"""How the simulated drive behaves where real drives differ: one frozen :class:`DriveOptions`.

Every field is a behaviour with its realistic default (a free-running, strictly standard CiA 402
drive); :meth:`DriveOptions.lockstep` is the old test accelerator (the drive advances one SYNC
period per SYNC frame and declares itself in 0x2FF0). ``sim/README.md`` has the table.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

INTERPOLATIONS = ("linear", "parabola")
LATE_SYNC = ("hold", "extrapolate")
LIMIT_REACTIONS = ("fault", "quick_stop")


@dataclass(frozen=True)
class DriveOptions:
    """Behaviours of the simulated drive (times in s, rates per frame, cycles of the drive's
    own loop at Fs unless the name says SYNC periods)."""

    #: CSP advances one SYNC period per SYNC frame (the old test accelerator); the drive says so
    #: in 0x2FF0:0 = 1. Everything else below is then the legacy behaviour.
    lockstep: bool = False
    #: 0x6502 lists mode 8 (CSP) and 0x6060 accepts it
    supports_csp: bool = True
    #: crystal offset of the drive's own clock [ppm] (its loop runs at Fs * (1 + ppm/1e6))
    clock_ppm: float = 0.0
    #: the loop clock is phase-locked to the average SYNC arrival (False: free-running, each
    #: SYNC restarts the interpolation segment)
    pll: bool = True
    #: PLL natural frequency [Hz] (second order, damping 0.7): slow, so host jitter of a few
    #: hundred us does not move the loop
    pll_bandwidth_hz: float = 0.2
    #: phase of the (average) SYNC arrival after the loop tick that samples it [cycles, 0..1)
    sync_phase_cycles: float = 0.25
    #: TPDO values are this many loop cycles older than the tick at or before the SYNC (0..2)
    tpdo_age_cycles: int = 0
    #: SYNC -> TPDO processing delay [s]: a (low, high) range drawn per SYNC (seeded) or fixed
    tpdo_delay_s: tuple[float, float] = (50e-6, 150e-6)
    #: share of synchronous TPDOs lost in the drive's transmit queue (overflow), seeded
    tpdo_loss: float = 0.0
    #: synchronous RPDO data take effect this many SYNCs after the next one (0: the next SYNC)
    rpdo_delay_syncs: int = 0
    #: interpolation between SYNC targets in CSP
    interpolation: str = "linear"
    #: no new target at a segment boundary (late SYNC): hold the last target or extrapolate
    late_sync: str = "hold"
    #: SYNC monitoring in CSP + Operation Enabled: fault 0x8700 after this many SYNC periods
    #: (0x1006 or 0x60C2) without a SYNC; 0: off
    sync_timeout_periods: float = 5.0
    #: the SYNC counter is echoed in 0x2030:0 (mappable): a vendor extra, off on a standard drive
    sync_echo: bool = False
    #: an RPDO COB-ID with bit 30 set is refused (abort 0x06090030), as CiA 301 reserves it
    strict: bool = True
    #: 0x6061 follows a 0x6060 write after this delay [s] (the mode changes then)
    mode_switch_delay_s: float = 0.003
    #: what a violated 0x607D / 0x607F / 0x6080 limit does: "fault" (0x8612 position, 0x8400
    #: speed) or "quick_stop" (Quick Stop Active, statusword bit 11)
    limit_reaction: str = "fault"
    #: 0x6077 torque actual: None = the instantaneous value at the sampling tick, else a
    #: first-order filter with this time constant [s]
    torque_filter_s: float | None = None
    #: 0x6076 motor rated torque [N·m]; None: Kt * current_limit_a / 3 (5 N·m on the paper axis)
    rated_torque_nm: float | None = None
    #: 0x6080 max motor speed [rpm] (0x607F max profile velocity defaults to the same speed)
    max_motor_speed_rpm: int = 4000
    #: 0x607E polarity the drive reports (bit 7 position, bit 6 velocity inverted)
    polarity: int = 0
    #: position units per revolution the drive reports in 0x608F/0x6092 (None: [sim]'s counts)
    position_units_per_rev: int | None = None
    #: 0x6007 abort connection option code after a heartbeat loss (0x1016): 0 none, 1 fault,
    #: 2 disable voltage, 3 quick stop; CiA 402's default is 1
    abort_connection: int = 1
    #: writing the flash on a 0x1010 "save" takes this long [s, world time]: the drive answers
    #: the store request only then, other SDO requests wait (``sim/storage.py``)
    store_time_s: float = 0.8

    def __post_init__(self) -> None:
        _check(self.interpolation in INTERPOLATIONS, "interpolation", self.interpolation)
        _check(self.late_sync in LATE_SYNC, "late_sync", self.late_sync)
        _check(self.limit_reaction in LIMIT_REACTIONS, "limit_reaction", self.limit_reaction)
        _check(0.0 <= self.sync_phase_cycles < 1.0, "sync_phase_cycles", self.sync_phase_cycles)
        _check(self.tpdo_age_cycles in (0, 1, 2), "tpdo_age_cycles", self.tpdo_age_cycles)
        _check(0 <= self.rpdo_delay_syncs <= 16, "rpdo_delay_syncs", self.rpdo_delay_syncs)
        _check(0.0 <= self.tpdo_loss <= 1.0, "tpdo_loss", self.tpdo_loss)
        lo, hi = self.tpdo_delay_s
        _check(0.0 <= lo <= hi < 0.1, "tpdo_delay_s", self.tpdo_delay_s)
        _check(self.pll_bandwidth_hz > 0.0, "pll_bandwidth_hz", self.pll_bandwidth_hz)
        _check(abs(self.clock_ppm) <= 1000.0, "clock_ppm", self.clock_ppm)
        _check(self.sync_timeout_periods >= 0.0, "sync_timeout_periods", self.sync_timeout_periods)
        _check(self.mode_switch_delay_s >= 0.0, "mode_switch_delay_s", self.mode_switch_delay_s)
        _check(self.abort_connection in (0, 1, 2, 3), "abort_connection", self.abort_connection)
        _check(0.0 <= self.store_time_s <= 60.0, "store_time_s", self.store_time_s)
        _check(
            0 < self.max_motor_speed_rpm < 2**31, "max_motor_speed_rpm", self.max_motor_speed_rpm
        )
        if self.torque_filter_s is not None:
            _check(self.torque_filter_s > 0.0, "torque_filter_s", self.torque_filter_s)
        if self.rated_torque_nm is not None:
            ok = math.isfinite(self.rated_torque_nm) and 0.001 <= self.rated_torque_nm < 4e6
            _check(ok, "rated_torque_nm", self.rated_torque_nm)

    @classmethod
    def lockstep_preset(cls, **overrides: object) -> DriveOptions:
        """The old SYNC-stepped drive (test accelerator): one SYNC period computed per SYNC
        frame, TPDOs sent at once with what the next cycle samples, parabolic interpolation,
        the SYNC counter echo in 0x2030, no strict COB-ID check, no mode-switch delay, no SYNC
        monitoring (no time passes for the axis between SYNCs)."""
        base = cls(
            lockstep=True,
            interpolation="parabola",
            sync_echo=True,
            strict=False,
            mode_switch_delay_s=0.0,
            sync_timeout_periods=0.0,
            tpdo_delay_s=(0.0, 0.0),
        )
        return dataclasses.replace(base, **overrides)  # type: ignore[arg-type]


def _check(ok: bool, name: str, value: object) -> None:
    if not ok:
        raise ValueError(f"DriveOptions.{name} (={value!r}) is out of range")
