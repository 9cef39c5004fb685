"""The drive's CiA 402 / CiA 301 parameter objects beyond the state machine (their values and
what they mean), served by :class:`~canfftune_sim.node.SimDrive`:

| object | unit | effect |
|---|---|---|
| 0x1016:1 consumer heartbeat time | node id << 16 \\| ms | heartbeat of that node watched |
| 0x6007 abort connection option | 0..3 | on a heartbeat loss: none, fault, disable, quick stop |
| 0x6066 following error time out | ms | 0x8611 only after \\|e\\| > 0x6065 for longer than this |
| 0x6073 max current | per mille of 0x6075 | limits the current command (with 0x2002:1) |
| 0x6075 motor rated current | mA | scale of 0x6073 and 0x6078 |
| 0x6076 motor rated torque | mN·m | scale of 0x6077 and 0x60B2 |
| 0x607D:1/2 software position limits | counts | a position demand outside stops the axis |
| 0x607F max profile velocity | counts/s | a faster position demand stops the axis |
| 0x6080 max motor speed | rpm | a faster velocity actual stops the axis |
| 0x607E polarity | bits 6/7 | reported (``DriveOptions.polarity``); the drive does not invert |
| 0x608F, 0x6091, 0x6092 | increments, revolutions, feed | position units per revolution: the
  ``[sim]`` counts per revolution (``DriveOptions.position_units_per_rev`` to make them differ) |

Defaults: rated torque ``Kt * current_limit_a / 3`` (5000 mN·m on the paper axis), rated current
= rated torque / Kt (10 000 mA), max current = the hardware limit (3000 per mille), no following
error time out, the full INTEGER32 range, 0x6080 = ``DriveOptions.max_motor_speed_rpm`` (4000)
and 0x607F the same speed in counts/s.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from canopen.sdo import SdoAbortedError

from .config import SimConfig
from .options import DriveOptions

#: 0x603F / EMCY code of a software position limit (CiA 402 "reference limit")
POSITION_LIMIT_CODE = 0x8612
#: 0x603F / EMCY code of an overspeed (CiA 402 "velocity speed controller")
SPEED_LIMIT_CODE = 0x8400
_ABORT_INVALID_VALUE = 0x06090030
_ABORT_TOO_HIGH = 0x06090031


class StandardObjects:
    """Values of the objects in the module docstring, and the conversions they imply."""

    #: (index, subindex) of the values 0x1010 "save" stores
    STORED = ((0x6007, 0), (0x6066, 0), (0x6073, 0), (0x607D, 1), (0x607D, 2), (0x607F, 0))

    def __init__(self, config: SimConfig, options: DriveOptions) -> None:
        self.config = config
        kt, limit_a = config.kt_nm_per_a, config.current_limit_a
        rated_nm = (
            kt * limit_a / 3.0 if options.rated_torque_nm is None else options.rated_torque_nm
        )
        self.rated_torque_mnm = max(1, int(round(rated_nm * 1000.0)))
        self.rated_current_ma = max(1, int(round(rated_nm / kt * 1000.0)))
        self.max_current_pm = min(int(round(limit_a * 1e6 / self.rated_current_ma)), 0xFFFF)
        self.fe_timeout_ms = 0
        self.position_min, self.position_max = -(2**31), 2**31 - 1
        self.max_motor_rpm = int(options.max_motor_speed_rpm)
        per_rev = config.position_counts_per_rev
        self.max_profile_counts_s = int(round(self.max_motor_rpm * per_rev / 60.0))
        self.abort_connection = int(options.abort_connection)
        self.consumer_heartbeat = 0
        self.polarity = int(options.polarity)
        units = options.position_units_per_rev
        self.units_per_rev = int(round(per_rev if units is None else units))
        #: called after a change that moves the current limit (the drive re-applies it)
        self.on_limit_change: Callable[[], None] = lambda: None

    # ---------------------------------------------------------------- conversions
    def current_limit_counts(self, manufacturer_counts: float) -> float:
        """The current command limit [current counts]: 0x2002:1 and 0x6073 * 0x6075."""
        a = self.max_current_pm * 1e-3 * self.rated_current_ma * 1e-3
        return min(manufacturer_counts, a * self.config.current_counts_per_a)

    def current_per_mille(self, current_counts: float) -> float:
        """0x6078 [per mille of 0x6075] of a current [current counts]."""
        amps = current_counts / self.config.current_counts_per_a
        return amps * 1e6 / self.rated_current_ma

    def torque_per_mille(self, current_counts: float) -> float:
        """0x6077 [per mille of 0x6076]: ``Kt`` times a current [current counts]."""
        nm = current_counts / self.config.current_counts_per_a * self.config.kt_nm_per_a
        return nm * 1e6 / self.rated_torque_mnm

    def offset_counts(self, per_mille: float) -> float:
        """A torque offset (0x60B2, per mille of 0x6076) as a current [current counts]."""
        amps = per_mille * self.rated_torque_mnm * 1e-6 / self.config.kt_nm_per_a
        return amps * self.config.current_counts_per_a

    def fe_timeout_cycles(self) -> int:
        """0x6066 in loop cycles (rounded up)."""
        return int(math.ceil(self.fe_timeout_ms * 1e-3 * self.config.fs_hz - 1e-9))

    @property
    def max_speed_counts_s(self) -> float:
        """0x6080 in counts/s."""
        return self.max_motor_rpm * self.config.position_counts_per_rev / 60.0

    def heartbeat_watch(self) -> tuple[int, float]:
        """0x1016:1 as (node id, time [s]); time 0: not watched."""
        raw = self.consumer_heartbeat
        return (raw >> 16) & 0x7F, (raw & 0xFFFF) * 1e-3

    def violation(self, demand: float, demand_speed: float, speed: float) -> int | None:
        """The fault code of a violated limit (position demand [counts], its speed and the
        velocity actual [counts/s]), or None."""
        if not self.position_min <= demand <= self.position_max:
            return POSITION_LIMIT_CODE
        if abs(demand_speed) > self.max_profile_counts_s or abs(speed) > self.max_speed_counts_s:
            return SPEED_LIMIT_CODE
        return None

    # ---------------------------------------------------------------- SDO
    def read(self, index: int, sub: int) -> Any:
        return {
            0x1016: lambda: self.consumer_heartbeat if sub == 1 else None,
            0x6007: lambda: self.abort_connection,
            0x6066: lambda: self.fe_timeout_ms,
            0x6073: lambda: self.max_current_pm,
            0x6075: lambda: self.rated_current_ma,
            0x6076: lambda: self.rated_torque_mnm,
            0x607D: lambda: {1: self.position_min, 2: self.position_max}.get(sub),
            0x607F: lambda: self.max_profile_counts_s,
            0x6080: lambda: self.max_motor_rpm,
            0x607E: lambda: self.polarity,
            0x608F: lambda: {1: self.units_per_rev, 2: 1}.get(sub),
            0x6091: lambda: {1: 1, 2: 1}.get(sub),
            0x6092: lambda: {1: self.units_per_rev, 2: 1}.get(sub),
        }[index]()

    def write(self, index: int, sub: int, value: int) -> None:
        """Apply an SDO write (range-checked by the server against the EDS already)."""
        if index == 0x1016 and sub == 1:
            node_id = (value >> 16) & 0xFF
            if value >> 24 or node_id > 127:
                raise SdoAbortedError(_ABORT_INVALID_VALUE)
            self.consumer_heartbeat = int(value)
        elif index == 0x6007:
            self.abort_connection = int(value)
        elif index == 0x6066:
            self.fe_timeout_ms = int(value)
        elif index == 0x6073:
            self.max_current_pm = int(value)
        elif index == 0x6075:
            self.rated_current_ma = int(value)
        elif index == 0x6076:
            self.rated_torque_mnm = int(value)
        elif index == 0x607D:
            lo, hi = (value, self.position_max) if sub == 1 else (self.position_min, value)
            if lo > hi:
                raise SdoAbortedError(_ABORT_INVALID_VALUE)
            self.position_min, self.position_max = int(lo), int(hi)
        elif index == 0x607F:
            self.max_profile_counts_s = int(value)
        elif index == 0x6080:
            self.max_motor_rpm = int(value)
        elif index == 0x607E:
            self.polarity = int(value)
        self.on_limit_change()

    def snapshot(self) -> dict[tuple[int, int], int]:
        """The values 0x1010 "save" keeps."""
        return {(i, s): int(self.read(i, s)) for i, s in self.STORED}

    def restore(self, stored: dict[tuple[int, int], int]) -> None:
        for (index, sub), value in stored.items():
            self.write(index, sub, value)

    INDICES = (
        0x1016,
        0x6007,
        0x6066,
        0x6073,
        0x6075,
        0x6076,
        0x607D,
        0x607E,
        0x607F,
        0x6080,
        0x608F,
        0x6091,
        0x6092,
    )
