"""The simulated drive with CiA 402 cyclic synchronous position (CSP) over PDOs: a free-running
drive as real ones are (``sim/README.md`` has every behaviour and its option).

:class:`SimCspDrive` is a :class:`~canfftune_sim.node.SimDrive` (program table, recorder, gains,
store as before) plus mode 8 (0x6060, listed in 0x6502), 4 RPDOs / 4 TPDOs (``sim/csp_pdo.py``),
SYNC consumption (0x1005, period 0x1006 in us or 0x60C2, window 0x1007, counter 0x1019),
0x607A target position and 0x60B2 torque offset.

Timing (defaults of :class:`~canfftune_sim.options.DriveOptions`):

- the loop ticks at its own Fs; a PLL (``sim/drive_clock.py``) locks it to the average SYNC
  arrival, ``sync_phase_cycles`` after a tick. ``r = period * Fs`` must be whole (a mode-8
  enable with another period is refused with 0x08000022);
- SYNC ``k`` latches the synchronous RPDO data received before it (``rpdo_delay_syncs`` more
  SYNCs later as an option); the interpolator (``sim/interp.py``) takes the latched target at
  the next segment boundary and reaches it ``r`` ticks later, so a TPDO shows a setpoint one
  SYNC period after it was sent; a late SYNC means hold (or extrapolate);
- synchronous TPDOs (type n = every n-th SYNC) carry what the last tick at or before the SYNC
  sampled (``tpdo_age_cycles`` older as an option) and leave ``tpdo_delay_s`` after it; a TPDO
  that would leave after the SYNC window 0x1007 is not sent; ``tpdo_loss`` drops some;
- no SYNC for ``sync_timeout_periods`` periods while following: fault 0x8700 + EMCY.

``DriveOptions.lockstep_preset()`` gives the old SYNC-stepped drive instead (``sim/lockstep.py``).
"""

from __future__ import annotations

import collections
import logging
from collections.abc import Callable
from typing import Any

from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError

from .cia402 import SW_FOLLOWS_TARGET, State, next_state
from .config import SimConfig
from .controller import unit_factors
from .csp_pdo import LOCKSTEP_OBJECT, Pdo, PdoTable, add_csp_objects
from .csp_tpdo import TpdoSender
from .drive_clock import SyncPll
from .drive_objects import Reader, Writer, clip_int
from .interp import Interpolator, Latch
from .lockstep import Lockstep
from .node import TABLE_MODE_BIT, SimDrive
from .program import PROGRAM_MODE

logger = logging.getLogger(__name__)

CSP_MODE = 8
#: 0x6502: bit 7 cyclic synchronous position (and bit 16, the program table)
SUPPORTED_MODES = (1 << 7) | TABLE_MODE_BIT
#: 0x603F / EMCY code of a SYNC loss (CiA 402 "sync controller")
SYNC_LOSS_CODE = 0x8700
#: EMCY code of an RPDO shorter than its mapping (CiA 301 "PDO not processed due to length")
PDO_LENGTH_CODE = 0x8210
_ABORT_DEVICE_STATE = 0x08000022
_ABORT_INVALID_VALUE = 0x06090030
_ABORT_TOO_LOW = 0x06090032

#: ``(SYNCs since enabling, TPDO number) -> None | "drop" | "delay"`` (delay: sent with the
#: next SYNC's TPDOs)
TpdoFault = Callable[[int, int], "str | None"]


class SimCspDrive(SimDrive):
    """The simulated drive with CSP (module docstring).

    :param tpdo_fault: see :data:`TpdoFault` (tests of the master's gap handling).
    Other parameters as :class:`~canfftune_sim.node.SimDrive`; SYNC and RPDO frames count as
    communication for the watchdog.
    """

    def __init__(
        self,
        config: SimConfig,
        seed: int | None = None,
        *,
        tpdo_fault: TpdoFault | None = None,
        **kwargs: Any,
    ) -> None:
        self.tpdo_fault = tpdo_fault
        self._csp_ready = False
        self._subscribed: dict[int, Callable[..., None]] = {}
        #: loop cycles spent following CSP targets (the whole session): a fault plan's
        #: ``At(program_cycle=n)`` fires at the n-th, as it does in a table program
        self.csp_cycles = 0
        super().__init__(config, seed, **kwargs)
        opts = self.options
        add_csp_objects(
            self.node.object_dictionary,
            config.node_id,
            echo=opts.sync_echo,
            lockstep=opts.lockstep,
        )
        self.unit_factors = unit_factors(config)
        self.tpdos = TpdoSender(self, [config.seed if seed is None else seed, 0x5D0])
        self.lockstep = Lockstep(self)
        self._csp_ready = True
        self._readers, self._writers = self.object_handlers()
        with self.lock:
            self.reset_communication()

    # ---------------------------------------------------------------- life cycle
    def reset_communication(self) -> None:
        if not self._csp_ready:
            return
        opts = self.options
        self.pdos = PdoTable(
            self.node.object_dictionary,
            self.config.node_id,
            strict=opts.strict,
            echo=opts.sync_echo,
        )
        self.sync_cob_id = 0x80
        self.cycle_period_us = 0
        self.ipol = (2, -3)  # 0x60C2: 2 ms
        self.sync_window_us = 0
        self.sync_overflow = 0
        self.sync_counter = 0
        #: SYNCs received in NMT Operational since power-on
        self.syncs = 0
        self.pll = SyncPll(self.clock, opts.sync_phase_cycles, opts.pll_bandwidth_hz)
        self.tpdos.reset()
        self.reset_motion()
        self.subscribe()

    def communication_entries(self) -> list[tuple[int, int]]:
        """The heartbeat objects, the SYNC objects and the PDO parameters (mapping before
        communication, COB-ID last, so a valid PDO is loaded as it was stored)."""
        out = [*super().communication_entries(), (0x1005, 0), (0x1007, 0), (0x1019, 0)]
        out.append((0x1006, 0))
        for n in range(4):
            for com, mapping in ((0x1400 + n, 0x1600 + n), (0x1800 + n, 0x1A00 + n)):
                out += [(mapping, s) for s in range(1, 9)] + [(mapping, 0)]
                out += [(com, s) for s in (2, 3, 5, 6, 1)]
        return out

    def reset_motion(self) -> None:
        """On enabling and on a mode change: hold where the demand is, forget old setpoints."""
        hold = float(self.axis.demand_counts)
        self.target = hold
        self.torque_offset = 0
        r = self.whole_cycles_per_sync() or 1
        self.interp = Interpolator(self.options.interpolation, self.options.late_sync, hold, r)
        self._latch_fifo: collections.deque[Latch] = collections.deque()
        self._latched: Latch | None = None
        self._restart = False
        self._k = 0  # SYNCs since enabling (in CSP)
        self.lockstep.reset(hold)
        self.pdos.reset_counts()
        self.timers.cancel("sync loss")

    def _reset(self) -> None:
        super()._reset()
        if self._csp_ready:
            self.pll = SyncPll(
                self.clock, self.options.sync_phase_cycles, self.options.pll_bandwidth_hz
            )

    def subscribe(self) -> None:
        """Listen to the SYNC COB-ID and the valid RPDOs (and the heartbeat consumer's node)."""
        super().subscribe()
        if self.network is None or not self._csp_ready:
            return
        want: dict[int, Callable[..., None]] = {self.sync_cob_id: self._on_sync}
        for pdo in self.pdos.rpdo:
            if pdo.valid:
                want.setdefault(pdo.can_id, self._on_rpdo)
        for cob, cb in list(self._subscribed.items()):
            if want.get(cob) is not cb:
                self.network.unsubscribe(cob, cb)
                del self._subscribed[cob]
        for cob, cb in want.items():
            if cob not in self._subscribed:
                self.network.subscribe(cob, cb)
                self._subscribed[cob] = cb

    def detach(self) -> None:
        self._subscribed = {}
        super().detach()

    # ---------------------------------------------------------------- periods and modes
    @property
    def cycles_per_sync(self) -> float:
        """Drive cycles per SYNC period, ``Fs * period``."""
        return self.period_s * self.config.fs_hz

    @property
    def period_s(self) -> float:
        """The SYNC period: 0x1006 if not 0, else 0x60C2 [s]."""
        if self.cycle_period_us:
            return self.cycle_period_us * 1e-6
        return self.ipol[0] * 10.0 ** self.ipol[1]

    def whole_cycles_per_sync(self) -> int | None:
        """``r`` if the period is a whole number (>= 1) of loop cycles, else None."""
        r = self.cycles_per_sync
        n = round(r)
        return n if n >= 1 and abs(r - n) < 1e-6 * max(r, 1.0) else None

    def following(self) -> bool:
        return (
            self.mode == CSP_MODE
            and self.state is State.OPERATION_ENABLED
            and not self.axis.fault_code
        )

    def supported_modes(self) -> int:
        return SUPPORTED_MODES if self.options.supports_csp else TABLE_MODE_BIT

    def accepts_mode(self, mode: int) -> bool:
        return mode == PROGRAM_MODE or (mode == CSP_MODE and self.options.supports_csp)

    def _refuse_csp_period(self) -> bool:
        """A free-running drive cannot follow SYNC at a period that is not whole loop cycles."""
        return not self.options.lockstep and self.whole_cycles_per_sync() is None

    def mode_changed(self) -> None:
        self.reset_motion()

    def set_state(self, state: State) -> None:
        before = self.state
        super().set_state(state)
        if state is State.OPERATION_ENABLED and before is not state:
            self.reset_motion()
        elif state is not State.OPERATION_ENABLED:
            self.timers.cancel("sync loss")

    def status_bits(self) -> int:
        word = super().status_bits()
        return word | (SW_FOLLOWS_TARGET if self.following() else 0)

    # ---------------------------------------------------------------- the control loop
    def tick(self) -> None:
        sampling = self.tpdos.sampling()
        if sampling:
            axis = self.axis
            p, v, i = axis.position_counts, axis.velocity_counts_s, axis.current_counts
        super().tick()
        if sampling:
            self.tpdos.sample(p, v, i, self._last_demand)

    def cycle(self) -> float:
        if not self.following():
            return super().cycle()
        self.csp_cycles += 1
        if self.faults.plan.program_moments:
            self.moments(self.faults.cycle(self.csp_cycles))
            if not self.following():  # an injected fault stopped it
                return float(self.axis.demand_counts)
        axis = self.axis
        if self.options.lockstep:
            return float(axis.demand_counts)  # the axis moves on SYNC only
        interp = self.interp
        if self.options.pll:
            if self.pll.is_boundary(self.clock.index):
                interp.start(self._take_latch())
        elif self._restart:
            self._restart = False
            interp.start(self._take_latch())
        demand = interp.next_demand(axis.ff_lead_cycles)
        vel = interp.vel
        fa, fv = self.unit_factors
        ff = (
            axis.kc
            + axis.kaff * interp.acc * fa
            + axis.kb * vel * fv
            + axis.kfff * ((vel > 0.0) - (vel < 0.0))
            + self.std.offset_counts(interp.offset)
        )
        axis.follow(demand, ff)
        return demand

    def _take_latch(self) -> Latch | None:
        latch, self._latched = self._latched, None
        return latch

    # ---------------------------------------------------------------- bus callbacks
    def _operational(self) -> bool:
        return self.node.nmt.state == "OPERATIONAL"

    def _on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if not self._operational():
            return
        self.communication()
        for pdo in self.pdos.rpdo:
            if pdo.valid and pdo.can_id == can_id:
                if not self._rpdo_fits(pdo, data):
                    continue
                pdo.data = bytes(data)
                if not pdo.synchronous:
                    self._apply_rpdo(pdo)

    def _rpdo_fits(self, pdo: Pdo, data: bytearray) -> bool:
        if len(data) * 8 >= sum(bits for _, _, bits in pdo.mapped()):
            return True
        self.emcy(PDO_LENGTH_CODE, 0x11)  # too short: not processed (CiA 301)
        return False

    def _apply_rpdo(self, pdo: Pdo) -> None:
        pos, data = 0, pdo.data or b""
        for index, _sub, bits in pdo.mapped():
            raw = data[pos : pos + bits // 8]
            pos += bits // 8
            var = self.node.object_dictionary[index]
            assert isinstance(var, ODVariable)
            value = var.decode_raw(raw)
            if index == 0x607A:
                self.target = float(value)
            elif index == 0x60B2:
                self.torque_offset = int(value)

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        nmt = self.node.nmt.state
        if nmt not in ("OPERATIONAL", "PRE-OPERATIONAL"):
            return
        self.communication()
        self.sync_counter = data[0] if data else 0
        if self.options.lockstep:
            if nmt == "OPERATIONAL":
                self._lockstep_sync()
            return
        r = self.whole_cycles_per_sync()
        if r is not None and self.options.pll:
            self.pll.on_sync(timestamp, r)
        if nmt != "OPERATIONAL":
            return
        self.syncs += 1
        for pdo in self.pdos.rpdo:
            if pdo.valid and pdo.synchronous and pdo.data is not None:
                self._apply_rpdo(pdo)
        self._latch_fifo.append(Latch(self.target, self.torque_offset))
        if len(self._latch_fifo) > self.options.rpdo_delay_syncs:
            self._latched = self._latch_fifo.popleft()
            self._restart = True
        if self.following() and self.options.sync_timeout_periods > 0:
            timeout = self.options.sync_timeout_periods * self.period_s
            self.timers.set("sync loss", timestamp + timeout, self._sync_lost)
        self.tpdos.on_sync(timestamp, self._k)
        self._k += 1

    def _lockstep_sync(self) -> None:
        self.syncs += 1
        for pdo in self.pdos.rpdo:
            if pdo.valid and pdo.synchronous and pdo.data is not None:
                self._apply_rpdo(pdo)
        k = self._k
        if self.following():
            self.lockstep.advance(k)
            self._k += 1
        self.tpdos.send_now(k)

    def _sync_lost(self) -> None:
        if self.following():
            logger.info("SYNC lost: none for %g periods", self.options.sync_timeout_periods)
            self.fault(SYNC_LOSS_CODE)

    # ---------------------------------------------------------------- SDO
    def object_handlers(self) -> tuple[dict[int, Reader], dict[int, Writer]]:
        readers, writers = super().object_handlers()
        if not self._csp_ready:
            return readers, writers
        for index in self._csp_indices():
            readers[index] = self._csp_reader(index)
            if index not in (0x2030, LOCKSTEP_OBJECT):
                writers[index] = self._csp_writer(index)
        writers[0x6040] = self._write_controlword_csp
        writers[0x6060] = self._write_mode_csp
        return readers, writers

    def _csp_reader(self, index: int) -> Reader:
        return lambda sub: self._read_csp(index, sub)

    def _csp_writer(self, index: int) -> Writer:
        return lambda sub, value: self._write_csp(index, sub, value)

    def _csp_indices(self) -> tuple[int, ...]:
        extra: tuple[int, ...] = (0x2030,) if self.options.sync_echo else ()
        extra += (LOCKSTEP_OBJECT,) if self.options.lockstep else ()
        pdo = tuple(b + n for b in (0x1400, 0x1600, 0x1800, 0x1A00) for n in range(4))
        return (0x1005, 0x1006, 0x1007, 0x1019, 0x607A, 0x60B2, 0x60C2, *extra, *pdo)

    def _read_csp(self, index: int, sub: int) -> Any:
        if PdoTable.handles(index):
            return self.pdos.read(index, sub)
        if index == 0x60C2:
            return {1: self.ipol[0], 2: self.ipol[1]}.get(sub)
        return {
            0x1005: lambda: self.sync_cob_id,
            0x1006: lambda: self.cycle_period_us,
            0x1007: lambda: self.sync_window_us,
            0x1019: lambda: self.sync_overflow,
            0x2030: lambda: self.sync_counter,
            LOCKSTEP_OBJECT: lambda: 1,
            0x607A: lambda: clip_int(self.target, 32),
            0x60B2: lambda: self.torque_offset,
        }[index]()

    def _write_csp(self, index: int, sub: int, value: Any) -> None:
        moving = self.following()
        if PdoTable.handles(index):
            self.pdos.write(index, sub, int(value))
            self.subscribe()
        elif index in (0x1006, 0x60C2):
            if moving:
                raise SdoAbortedError(_ABORT_DEVICE_STATE)
            self._write_period(index, sub, int(value))
        elif index == 0x1007:
            self.sync_window_us = int(value)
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
            self.subscribe()
        elif index == 0x607A:
            self.target = float(value)
        elif index == 0x60B2:
            self.torque_offset = int(value)

    def _write_period(self, index: int, sub: int, value: int) -> None:
        us, ipol = self.cycle_period_us, self.ipol
        if index == 0x1006:
            us = value
        else:
            ipol = (value, ipol[1]) if sub == 1 else (ipol[0], value)
        period_s = us * 1e-6 if us else ipol[0] * 10.0 ** ipol[1]
        if (us or index == 0x60C2) and period_s * self.config.fs_hz < 1.0 - 1e-9:
            raise SdoAbortedError(_ABORT_TOO_LOW)  # faster than the drive's loop
        self.cycle_period_us, self.ipol = us, ipol

    def _write_mode_csp(self, sub: int, value: int) -> None:
        if value == CSP_MODE and self.program.running:
            raise SdoAbortedError(_ABORT_DEVICE_STATE)  # a table program is running
        if value == CSP_MODE and self.power_on() and self._refuse_csp_period():
            raise SdoAbortedError(_ABORT_DEVICE_STATE)
        self.objects.write_mode(sub, value)

    def _write_controlword_csp(self, sub: int, value: int) -> None:
        enabling = next_state(self.state, value, self.controlword) is State.OPERATION_ENABLED
        csp = CSP_MODE in (self.mode, self.mode_requested)
        if enabling and self.state is not State.OPERATION_ENABLED and csp:
            if self._refuse_csp_period():
                logger.info("Enable refused: %g loop cycles per SYNC", self.cycles_per_sync)
                raise SdoAbortedError(_ABORT_DEVICE_STATE)
        self.objects.write_controlword(sub, value)
