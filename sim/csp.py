"""The simulated drive with CiA 402 cyclic synchronous position (CSP) over PDOs, advanced per SYNC.

:class:`SimCspDrive` is a :class:`~canfftune_sim.node.SimDrive` (the program table, recorder,
gains and store all work as before) plus what a standard CSP drive has (docs/csp.md has the
object list):

- modes of operation 0x6060 = 8 (CSP) besides -1 (program table); 0x6502 says which;
- 4 RPDOs / 4 TPDOs configured over SDO (``sim/csp_pdo.py``); SYNC (0x1005, default 0x80) with
  an optional counter byte, echoed in 0x2030 (mappable); NMT Operational needed for PDOs;
- 0x607A target position [counts, absolute], 0x60B2 torque offset [per mille of 0x6076],
  0x6076 motor rated torque [mN·m], 0x6077 torque actual [per mille of 0x6076];
- the SYNC period from 0x60C2 (interpolation time period) or 0x1006 (communication cycle
  period, µs, if not 0): ``r = Fs * period`` drive cycles per SYNC (>= 1, need not be whole).

Timing (one SYNC k at time ``t_k = k * period``): the RPDOs received before SYNC k give the
target ``p_k``. The drive then computes the cycles ``j`` with ``k*r <= j < (k+1)*r`` (counted from
enabling), the demand moving from ``p_{k-1}`` (reached at ``t_k``) to ``p_k`` (reached at
``t_{k+1}``) on the parabola through ``p_{k-2}, p_{k-1}, p_k``: one SYNC period of setpoint latency,
as a drive that interpolates between setpoints has. DesVel/DesAcc of its feedforward are that
parabola's derivatives (``ff_lead_cycles`` ahead), so with ``r = 1`` they are the central
differences of the program-table mode, one cycle later. The torque offset received with ``p_k``
is interpolated the same way (linearly from the previous one) and added to the current command,
so it acts when the demand is at ``p_k``. After the cycles, every valid TPDO of
type 1..240 is sent with what the next cycle samples (like the recorder: position actual,
velocity actual = backward difference [counts/s], current actual [current counts]). So TPDO k
describes the instant at which the demand is ``p_k``.

Virtual time passes only on SYNC (while Operation Enabled in CSP mode), so a run depends on the
frames received only, never on thread timing. :attr:`SimCspDrive.tpdo_fault` can drop or delay a
TPDO (tests of the master's gap handling).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import canopen
import numpy as np
from canopen.sdo import SdoAbortedError

from .cia402 import State
from .config import SimConfig
from .controller import unit_factors
from .csp_pdo import PdoTable, add_csp_objects
from .node import EDS_PATH, SimDrive

CSP_MODE = 8
PROGRAM_MODE = -1
#: 0x6502: bit 7 cyclic synchronous position, bit 16 (manufacturer) the program table
SUPPORTED_MODES = (1 << 7) | (1 << 16)
_FF_ATTRS = {1: "kaff", 2: "kb", 3: "kfff", 4: "kc", 5: "ff_lead_cycles"}
_ABORT_DEVICE_STATE = 0x08000022
_ABORT_INVALID_VALUE = 0x06090030
_ABORT_TOO_LOW = 0x06090032

#: ``(cycle since enabling, TPDO number) -> None | "drop" | "delay"`` (delay: sent at the next SYNC)
TpdoFault = Callable[[int, int], "str | None"]


class SimCspDrive(SimDrive):
    """The simulated drive with CSP (module docstring).

    :param rated_torque_nm: 0x6076; default ``Kt * current_limit_a / 3`` (rounded to mN·m).
    :param tpdo_fault: see :data:`TpdoFault`.
    Other parameters (and ``faults``, ``watchdog_s``) as :class:`~canfftune_sim.node.SimDrive`;
    SYNC and RPDO frames count as communication for the watchdog.
    """

    def __init__(
        self,
        config: SimConfig,
        seed: int | None = None,
        realtime: bool = False,
        *,
        chunk_cycles: int = 100,
        eds_path: str | Path = EDS_PATH,
        rated_torque_nm: float | None = None,
        tpdo_fault: TpdoFault | None = None,
        **kwargs: Any,
    ) -> None:
        rated = (
            config.kt_nm_per_a * config.current_limit_a / 3.0
            if rated_torque_nm is None
            else rated_torque_nm
        )
        self.rated_torque_mnm = int(round(rated * 1000.0))
        if not 1 <= self.rated_torque_mnm < 2**32:
            raise ValueError(f"rated_torque_nm (={rated_torque_nm!r}) must be 0.001..4e6 N·m")
        self.tpdo_fault = tpdo_fault
        self._subscribed: dict[int, Callable[..., None]] = {}
        super().__init__(
            config, seed, realtime, chunk_cycles=chunk_cycles, eds_path=eds_path, **kwargs
        )
        add_csp_objects(self.node.object_dictionary, config.node_id)
        self._fa, self._fv = unit_factors(config)
        self._one = np.zeros(1, dtype=np.int32)
        with self._lock:
            self._reset_csp()

    # ---------------------------------------------------------------- life cycle
    def _reset(self) -> None:
        super()._reset()
        if hasattr(self, "_fa"):
            self._reset_csp()

    def _reset_csp(self) -> None:
        self.pdos = PdoTable(self.node.object_dictionary, self.config.node_id)
        self.sync_cob_id = 0x80
        self.cycle_period_us = 0
        self.ipol = (1, -3)  # 0x60C2: 1 ms
        self.sync_overflow = 0
        self.sync_echo = 0
        #: SYNCs received in NMT Operational since power-on
        self.syncs = 0
        self._delayed: list[tuple[int, bytes]] = []
        self._csp_reset_motion()
        self._resubscribe()

    def _csp_reset_motion(self) -> None:
        """Setpoint history on enabling: hold where the demand is."""
        hold = float(self.axis.demand_counts)
        self.target = hold
        self.torque_offset = self._offset_prev = 0
        self._hist = (hold, hold)
        self._k = 0  # SYNCs since enabling (in CSP)

    def attach(self, network: canopen.Network) -> None:
        super().attach(network)
        self._resubscribe()

    def detach(self) -> None:
        if self.node.has_network():
            net = self.node.network
            for cob, cb in self._subscribed.items():
                net.unsubscribe(cob, cb)
            self._subscribed = {}
        super().detach()

    def _resubscribe(self) -> None:
        """Listen to the SYNC COB-ID and the valid RPDOs (and nothing else)."""
        if not self.node.has_network():
            return
        want: dict[int, Callable[..., None]] = {self.sync_cob_id: self._on_sync}
        for pdo in self.pdos.rpdo:
            if pdo.valid:
                want.setdefault(pdo.can_id, self._on_rpdo)
        net = self.node.network
        for cob, cb in list(self._subscribed.items()):
            if want.get(cob) is not cb:
                net.unsubscribe(cob, cb)
                del self._subscribed[cob]
        for cob, cb in want.items():
            if cob not in self._subscribed:
                net.subscribe(cob, cb)
                self._subscribed[cob] = cb

    @property
    def cycles_per_sync(self) -> float:
        """Drive cycles per SYNC period, ``Fs * period``."""
        period_s = (
            self.cycle_period_us * 1e-6
            if self.cycle_period_us
            else self.ipol[0] * 10.0 ** self.ipol[1]
        )
        return period_s * self.config.fs_hz

    def _following(self) -> bool:
        return (
            self.mode == CSP_MODE
            and self.state is State.OPERATION_ENABLED
            and not self.axis.fault_code
        )

    # ---------------------------------------------------------------- state changes
    def _set_state(self, state: State) -> None:
        before = self.state
        super()._set_state(state)
        if state is State.OPERATION_ENABLED and before is not state:
            self.pdos.reset_counts()
            self._csp_reset_motion()

    def _start_program(self) -> None:
        if self.mode == CSP_MODE:
            raise SdoAbortedError(_ABORT_DEVICE_STATE)
        super()._start_program()

    # ---------------------------------------------------------------- bus callbacks
    def _on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            if self.node.nmt.state != "OPERATIONAL":
                return
            self._last_request = time.monotonic()  # communication, for the watchdog
            for pdo in self.pdos.rpdo:
                if pdo.valid and pdo.can_id == can_id:
                    pdo.data = bytes(data)
                    if pdo.trans_type >= 254:
                        self._apply_rpdo(pdo.data, pdo.mapped())

    def _apply_rpdo(self, data: bytes, mapped: list[tuple[int, int, int]]) -> None:
        pos = 0
        for index, _sub, bits in mapped:
            raw = data[pos : pos + bits // 8]
            pos += bits // 8
            if len(raw) < bits // 8:
                return  # short frame: ignored, as a drive would
            obj = self.node.object_dictionary[index]
            value = obj.decode_raw(raw)
            if index == 0x607A:
                self.target = float(value)
            elif index == 0x60B2:
                self.torque_offset = int(value)

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            if self.node.nmt.state != "OPERATIONAL":
                return
            self._last_request = time.monotonic()
            self.syncs += 1
            self.sync_echo = data[0] if data else 0
            for pdo in self.pdos.rpdo:
                if pdo.valid and pdo.trans_type <= 240 and pdo.data is not None:
                    self._apply_rpdo(pdo.data, pdo.mapped())
            k = self._k
            if self._following():
                self._advance()
            self._send_tpdos(k)

    def _advance(self) -> None:
        """Compute the drive cycles of one SYNC period (lock held).

        Each cycle is a one-entry program on the axis with the feedforward of the cycle passed
        as its ``kc`` (the gains themselves are set back afterwards, before the lock is
        released, so SDO never sees the difference)."""
        axis = self.axis
        g = {attr: getattr(axis, attr) for attr in _FF_ATTRS.values()}
        try:
            for attr in _FF_ATTRS.values():
                setattr(axis, attr, 0.0)
            self._advance_cycles(g)
        finally:
            for attr, value in g.items():
                setattr(axis, attr, value)

    def _advance_cycles(self, g: dict[str, float]) -> None:
        axis, r = self.axis, self.cycles_per_sync
        p2, p1 = self._hist
        p0 = self.target
        c1, c2 = 0.5 * (p0 - p2), 0.5 * (p0 - 2.0 * p1 + p2)
        lead = g["ff_lead_cycles"] / r
        kdt, kt = self.config.current_counts_per_a, self.config.kt_nm_per_a
        per_mille = self.rated_torque_mnm * 1e-6 / kt * kdt  # current counts per mille
        o1, o0 = self._offset_prev * per_mille, self.torque_offset * per_mille
        acc = 2.0 * c2 / (r * r) * self._fa * g["kaff"]
        lsb = self.config.program_lsb_per_count
        s0 = self._k * r
        for j in range(math.ceil(s0), math.ceil(s0 + r)):
            f = (j - s0) / r
            vel = (c1 + 2.0 * c2 * (f + lead)) / r
            axis.kc = (
                g["kc"]
                + o1
                + f * (o0 - o1)
                + acc
                + g["kb"] * vel * self._fv
                + g["kfff"] * float(np.sign(vel))
            )
            demand = p1 + f * (c1 + f * c2)
            self._one[0] = round((demand - axis.demand_counts) * lsb)
            axis.start_program(self._one)
            axis.advance(1)
            if axis.fault_code:
                self._fault(int(axis.fault_code))
                break
        self._hist = (p1, p0)
        self._offset_prev = self.torque_offset
        self._k += 1

    def _send_tpdos(self, k: int) -> None:
        net = self.node.network
        for cob, payload in self._delayed:
            net.send_message(cob, payload)
        self._delayed = []
        for pdo in self.pdos.tpdo:
            if not (pdo.valid and 1 <= pdo.trans_type <= 240) or self.syncs % pdo.trans_type:
                continue
            payload = b"".join(self._pdo_bytes(i, s) for i, s, _ in pdo.mapped())
            fault = self.tpdo_fault(k, pdo.number) if self.tpdo_fault else None
            if fault == "drop":
                continue
            if fault == "delay":
                self._delayed.append((pdo.can_id, payload))
                continue
            net.send_message(pdo.can_id, payload)

    def _pdo_bytes(self, index: int, sub: int) -> bytes:
        """What the TPDO carries for an object (the SDO readers, not counted as SDO requests)."""
        obj = self.node.object_dictionary[index]
        var = obj if sub == 0 and not hasattr(obj, "subindices") else obj[sub]
        reader = self._readers.get(index)
        value = reader(self, sub) if reader is not None else None
        return bytes(var.encode_raw(var.default if value is None else value))

    # ---------------------------------------------------------------- SDO: readers / writers
    def _torque_actual(self) -> int:
        torque_mnm = (
            self.axis.current_counts
            / self.config.current_counts_per_a
            * self.config.kt_nm_per_a
            * 1000.0
        )
        return int(min(max(round(torque_mnm * 1000.0 / self.rated_torque_mnm), -32768), 32767))

    def _read_csp(self, index: int, sub: int) -> Any:
        if PdoTable.handles(index):
            return self.pdos.read(index, sub)
        if index == 0x60C2:
            return {1: self.ipol[0], 2: self.ipol[1]}.get(sub)
        return {
            0x1005: lambda: self.sync_cob_id,
            0x1006: lambda: self.cycle_period_us,
            0x1019: lambda: self.sync_overflow,
            0x2030: lambda: self.sync_echo,
            0x6076: lambda: self.rated_torque_mnm,
            0x6077: self._torque_actual,
            0x607A: lambda: int(round(self.target)),
            0x60B2: lambda: self.torque_offset,
            0x6502: lambda: SUPPORTED_MODES,
        }[index]()

    def _write_csp(self, index: int, sub: int, value: Any) -> None:
        moving = self._following()
        if PdoTable.handles(index):
            self.pdos.write(index, sub, int(value))
            self._resubscribe()
        elif index in (0x1006, 0x60C2):
            if moving:
                raise SdoAbortedError(_ABORT_DEVICE_STATE)
            us, ipol = self.cycle_period_us, self.ipol
            if index == 0x1006:
                us = int(value)
            else:
                ipol = (int(value), ipol[1]) if sub == 1 else (ipol[0], int(value))
            period_s = us * 1e-6 if us else ipol[0] * 10.0 ** ipol[1]
            if (us or index == 0x60C2) and period_s * self.config.fs_hz < 1.0 - 1e-9:
                raise SdoAbortedError(_ABORT_TOO_LOW)  # faster than the drive's loop
            self.cycle_period_us, self.ipol = us, ipol
        elif index == 0x1019:
            if self.cycle_period_us or moving:
                raise SdoAbortedError(_ABORT_DEVICE_STATE)  # CiA 301: only while 0x1006 = 0
            if value == 1 or value > 240:
                raise SdoAbortedError(_ABORT_INVALID_VALUE)
            self.sync_overflow = int(value)
        elif index == 0x1005:
            if value & (1 << 30) or value & (1 << 29):
                raise SdoAbortedError(_ABORT_INVALID_VALUE)  # we consume, never produce, SYNC
            self.sync_cob_id = int(value) & 0x7FF
            self._resubscribe()
        elif index == 0x607A:
            self.target = float(value)
        elif index == 0x60B2:
            self.torque_offset = int(value)

    def _write_mode_csp(self, sub: int, value: int) -> None:
        if value not in (PROGRAM_MODE, CSP_MODE):
            raise SdoAbortedError(_ABORT_INVALID_VALUE)
        if value == CSP_MODE and self.program_status == 1:
            raise SdoAbortedError(_ABORT_DEVICE_STATE)  # a table program is running
        if value != self.mode:
            self._csp_reset_motion()
        self.mode = value

    _CSP_INDICES = (
        0x1005,
        0x1006,
        0x1019,
        0x2030,
        0x6076,
        0x6077,
        0x607A,
        0x60B2,
        0x60C2,
        0x6502,
        *(b + n for b in (0x1400, 0x1600, 0x1800, 0x1A00) for n in range(4)),
    )
    _readers = {
        **SimDrive._readers,
        **{i: (lambda s, sub, i=i: s._read_csp(i, sub)) for i in _CSP_INDICES},
    }
    _writers = {
        **SimDrive._writers,
        **{
            i: (lambda s, sub, v, i=i: s._write_csp(i, sub, v))
            for i in _CSP_INDICES
            if i not in (0x2030, 0x6076, 0x6077, 0x6502)
        },
        0x6060: _write_mode_csp,
    }
