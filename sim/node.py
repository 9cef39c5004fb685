"""The simulated drive on the bus: a :class:`canopen.LocalNode` serving ``feed_drive.eds``, a node
of the simulated World (``sim/world.py``).

:class:`SimDrive` is the CANopen side of the simulated servo drive (the contract is
``docs/drive-interface.md``). It owns

- a :class:`canopen.LocalNode` whose SDO server is a
  :class:`~canfftune_sim.sdo_block.BlockSdoServer`, on a :class:`canopen.Network` over the
  World's port without a notifier: the World calls :meth:`SimDrive.on_frame`, which feeds
  ``network.notify``;
- a :class:`~canfftune_sim.axis.SimAxis` (plant + controller) whose control loop ticks at its own
  Fs at all times (:class:`~canfftune_sim.drive_clock.LoopClock`): holding while enabled and
  idle, power stage off while disabled, playing the program table (``sim/program.py``);
- the CiA 402 state machine (``sim/cia402.py``) on 0x6040/0x6041, 0x603F + EMCY on a fault, the
  standard parameter objects of ``sim/standard.py`` (current limit, limits, heartbeat consumer);
- 0x1010 store (``sim/storage.py``): a "non-volatile" copy of the group of parameters asked for
  (all, communication, application, the control loop's gains) that survives :meth:`power_cycle`
  (also NMT reset node); writing the flash takes ``store_time_s`` of world time;
- the heartbeat producer (0x1017), the heartbeat consumer (0x1016 + 0x6007), optionally a
  communication watchdog (``watchdog_s``), all in world time;
- optionally injected faults (``faults``, :mod:`canfftune_sim.faults`), the frame-level ones in
  a :class:`~canfftune_sim.faults.FaultyLink` between the drive and its port.

Time is the World's (``world.now``), never the host's: every timed action is a
``next_wakeup()`` time. Loop ticks are computed when they are due (one wake-up per tick while the
power stage is on, in batches while it is off) and before any frame is handled, so a frame sees
the axis exactly as it is at its arrival. All callbacks run with ``world.lock`` held.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from pathlib import Path
from types import TracebackType
from typing import Any

import can
import canopen

from .axis import SimAxis
from .cia402 import (
    SW_FOLLOWING_ERROR,
    SW_INTERNAL_LIMIT,
    SW_REMOTE,
    SW_TARGET_REACHED,
    State,
)
from .config import SimConfig, load_sim_config
from .drive_clock import LoopClock
from .drive_objects import ObjectServer, Reader, Writer
from .faults import FaultPlan, FaultState, FaultyLink
from .options import DriveOptions
from .program import PROGRAM_MODE, ProgramTable
from .sdo_block import BlockSdoServer, find_variable, install
from .standard import StandardObjects
from .storage import Storage
from .supervision import COMMUNICATION_ERROR_CODE, Supervision
from .timers import EPS_S, Timers

logger = logging.getLogger(__name__)

#: The object dictionary served by the simulated drive
EDS_PATH = Path(__file__).with_name("feed_drive.eds")
#: 0x1010:1 "save" signature (CiA 301)
SAVE_SIGNATURE = 0x65766173
#: 0x603F / EMCY code of a following error (CiA 402)
FOLLOWING_ERROR_CODE = 0x8611
#: 0x6502: bit 16 (manufacturer): the program table
TABLE_MODE_BIT = 1 << 16
#: while the power stage is off, ticks are computed in batches this long [s]
IDLE_BATCH_S = 0.05
_POWER_ON = frozenset((State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE))


class SimDrive:
    """The simulated CANopen servo drive.

    :param config: The simulated hardware (the profile's ``[sim]`` table).
    :param seed: Seed of the axis' noise generator; ``None``: ``config.seed``.
    :param options: Behaviours where drives differ (:class:`~canfftune_sim.options.DriveOptions`).
    :param faults: Faults to inject (:mod:`canfftune_sim.faults`); ``None``: none.
    :param watchdog_s: Communication watchdog [s] (world time): no SDO request (SYNC, RPDO) for
        this long while the power stage is on trips fault 0x8130. ``None``: no watchdog.
    :param eds_path: The object dictionary to serve.

    :meth:`attach` puts it on a World, :meth:`close` (or ``with``) takes it off.
    """

    def __init__(
        self,
        config: SimConfig,
        seed: int | None = None,
        *,
        options: DriveOptions | None = None,
        faults: FaultPlan | None = None,
        watchdog_s: float | None = None,
        eds_path: str | Path = EDS_PATH,
    ) -> None:
        if watchdog_s is not None and not watchdog_s > 0:
            raise ValueError(f"watchdog_s (={watchdog_s}) must be > 0 or None")
        self.config = config
        self.seed = seed
        self.options = options or DriveOptions()
        self.faults = FaultState(faults or FaultPlan(), config.node_id)
        self.watchdog_s = watchdog_s
        #: every SDO request that reached the drive, in order: (op, index, subindex, value or
        #: None); for tests that check what the tool did when
        self.requests: deque[tuple[str, int, int, Any]] = deque(maxlen=100_000)
        self.world: Any = None
        self.network: canopen.Network | None = None
        self._link: FaultyLink | None = None
        self._port: can.BusABC | None = None
        self._tx: can.BusABC | None = None
        self._own_lock = threading.RLock()
        self._closed = False
        self.timers = Timers()
        self.clock = LoopClock(config.fs_hz, 0.0, self.options.clock_ppm)
        self.node = canopen.LocalNode(config.node_id, str(eds_path))
        self.sdo: BlockSdoServer = install(self.node)
        self.supervision = Supervision(self)
        self.storage = Storage(self)
        od = self.node.object_dictionary
        limit = find_variable(od, 0x2002, 1)  # REAL32: canopen types .max as int, a float works
        limit.max = config.current_limit_a * config.current_counts_per_a  # type: ignore[assignment]
        find_variable(od, 0x2020, 2).max = config.recorder_max_samples
        self.std = StandardObjects(config, self.options)
        self.std.on_limit_change = self._apply_limits
        self.program = ProgramTable(self)
        self._nv_store: dict[str, float] = {}
        self._nv_objects: dict[tuple[int, int], int] = {}
        self.objects = ObjectServer(self)
        self.sdo.download_checks.append(self.objects.check_download)
        self.node.add_read_callback(self.objects.on_read)
        self.node.add_write_callback(self.objects.on_write)
        self._readers, self._writers = self.object_handlers()
        self._reset()

    @classmethod
    def from_profile(cls, path: str | Path, seed: int | None = None, **kwargs: Any) -> SimDrive:
        """A drive simulating the ``[sim]`` table of the profile TOML file at ``path``."""
        return cls(load_sim_config(path), seed=seed, **kwargs)

    @property
    def lock(self) -> threading.RLock:
        """The lock every callback runs under: the World's once attached."""
        return self.world.lock if self.world is not None else self._own_lock

    def now(self) -> float:
        return float(self.world.now) if self.world is not None else self.clock.next_s

    # ---------------------------------------------------------------- life cycle
    def _reset(self) -> None:
        """Power-on state: EDS/config defaults, then the stored parameters."""
        self.axis = SimAxis(self.config, seed=self.seed)
        self.manufacturer_limit_counts = self.axis.current_limit_counts
        self.std = StandardObjects(self.config, self.options)
        self.std.on_limit_change = self._apply_limits
        for attr, value in self._nv_store.items():
            if attr == "current_limit_counts":
                self.manufacturer_limit_counts = value
            else:
                setattr(self.axis, attr, value)
        self.std.restore(self._nv_objects)
        self._apply_limits()
        self.axis.enabled = False
        self.node.data_store.clear()
        self.state = State.SWITCH_ON_DISABLED
        self.controlword = 0
        self.error_code = 0
        self.mode = self.mode_requested = PROGRAM_MODE
        self.internal_limit = False
        self.program.reset()
        self.timers.clear()
        self.sdo.forget_held()
        self.clock.restart(self.now())
        self._last_demand = self.axis.demand_counts
        self._stale: dict[tuple[int, int], tuple[float, int]] = {}
        self.reset_communication()
        self.storage.load_communication()

    def reset_communication(self) -> None:
        """Hook: communication objects back to their defaults (power-on)."""

    def communication_entries(self) -> list[tuple[int, int]]:
        """The communication parameters 0x1010 sub 1/2 save, in the order they are loaded
        again (``sim/storage.py``): the heartbeat producer and consumer."""
        return [(0x1017, 0), (0x1016, 1)]

    def read_entry(self, index: int, sub: int) -> Any:
        """A parameter's value as the drive holds it (for the store)."""
        reader = self._readers.get(index)
        if reader is not None:
            value = reader(sub)
            if value is not None:
                return value
        return find_variable(self.node.object_dictionary, index, sub).decode_raw(
            self.node.get_data(index, sub, check_readable=False)
        )

    def write_entry(self, index: int, sub: int, value: Any) -> None:
        """Load a stored parameter (no SDO; the heartbeat producer starts at the boot-up)."""
        writer = self._writers.get(index)
        if writer is not None:
            writer(sub, value)
        else:
            var = find_variable(self.node.object_dictionary, index, sub)
            self.node.data_store.setdefault(index, {})[sub] = bytes(var.encode_raw(value))

    def _apply_limits(self) -> None:
        """The current command limit and the following-error time out into the axis."""
        self.axis.current_limit_counts = self.std.current_limit_counts(
            self.manufacturer_limit_counts
        )
        self.axis.following_error_timeout_cycles = self.std.fe_timeout_cycles()

    def attach(self, world: Any, name: str | None = None) -> None:
        """Put the drive on ``world`` (its port, its network) and send a boot-up."""
        if self.world is not None:
            raise RuntimeError("the drive is already attached to a World")
        with world.lock:
            self.world = world
            self.clock.restart(world.now)
            self.timers.clear()
            node: Any = self
            if self.faults.plan.on_frames:
                node = self._link = FaultyLink(self, self.faults)
            port = self._port = world.attach(node, name=name or f"drive-{self.config.node_id}")
            self._tx = self._link.port(port) if self._link is not None else port
            self.network = canopen.Network(self._tx)
            self.network.add_node(self.node)
            self.network.subscribe(0, self._on_nmt)
            self.network.subscribe(self.sdo.rx_cobid, self._on_request_frame)
            self.subscribe()
            self.communication()
            fault = self.faults.plan.fault
            if fault is not None and fault.immediate:  # faulted before anyone talks to it
                self.faults.count("fault")
                self.fault(FOLLOWING_ERROR_CODE)
            self._boot()

    def subscribe(self) -> None:
        """Hook: (re)subscribe the COB-IDs the drive listens to besides SDO and NMT."""
        self.supervision.subscribe()

    def detach(self) -> None:
        """Take the drive off its World (no-op if not attached)."""
        world = self.world
        if world is None:
            return
        with world.lock:
            world.detach(self._link if self._link is not None else self)
            if self.network is not None:
                del self.network[self.config.node_id]
                self.network.bus = None
            for bus in {id(b): b for b in (self._tx, self._port) if b is not None}.values():
                bus.shutdown()
            self.world = self.network = self._tx = self._port = self._link = None
            self.timers.clear()

    def _boot(self) -> None:
        if self.network is not None:
            self.node.nmt.send_command(0x81)  # INITIALISING: sends the boot-up message
            self.node.nmt.send_command(0x80)  # then PRE-OPERATIONAL (starts the heartbeat)

    def power_cycle(self) -> None:
        """Switch the drive off and on: all but the stored parameters back to their defaults
        (axis with the same seed, state machine, table, recorder, communication), a new loop
        clock, and a boot-up message. Called by the host (a test), not from a World callback:
        in virtual mode the World then runs until the boot-up message has been delivered."""
        self._power_cycle()
        if self.world is not None:
            self.world.settle()

    def _power_cycle(self) -> None:
        with self.lock:
            if self._closed:
                return
            self._reset()
            if self.network is not None:
                self.subscribe()
                self.communication()
            self._boot()

    def close(self) -> None:
        """Take the drive off the World. Idempotent."""
        if self._closed:
            return
        self.detach()
        self._closed = True

    def __enter__(self) -> SimDrive:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # ---------------------------------------------------------------- the World's node API
    def power_on(self) -> bool:
        """The power stage is on (Operation Enabled or Quick Stop Active)."""
        return self.state in _POWER_ON

    def next_wakeup(self) -> float:
        """World time of the drive's next own action [s]: a timer, or the next loop tick
        (power stage on; off: the end of the present batch of ticks)."""
        tick = self.clock.next_s
        if not self.power_on():
            tick += IDLE_BATCH_S
        first = self.timers.first
        return first if first < tick else tick

    def wake(self) -> None:
        now = self.world.now
        self.run_ticks(now, inclusive=True)
        if self.timers.first <= now + EPS_S:
            self.timers.run_due(now)

    def on_frame(self, msg: can.Message) -> None:
        """A frame delivered at ``msg.timestamp`` (= ``world.now``): the loop first computes
        every tick before it, then the frame goes to canopen."""
        self.run_ticks(msg.timestamp, inclusive=False)
        if self.network is not None:
            self.network.notify(msg.arbitration_id, msg.data, msg.timestamp)

    def run_ticks(self, until_s: float, inclusive: bool) -> None:
        """Compute the loop ticks due before (``inclusive``: at or before) ``until_s``."""
        clock = self.clock
        limit = until_s + EPS_S if inclusive else until_s - EPS_S
        while clock.next_s <= limit:
            self.tick()
            clock.step()

    # ---------------------------------------------------------------- the control loop
    def tick(self) -> None:
        """One loop cycle at ``clock.next_s``: the cycle of the active mode, then the limits."""
        axis = self.axis
        if self.state not in _POWER_ON:
            axis.advance(1)
            return
        demand = self.cycle()
        dv = (demand - self._last_demand) * self.config.fs_hz
        self._last_demand = demand
        if axis.fault_code:
            self.fault(int(axis.fault_code))
            return
        std = self.std
        if (
            not std.position_min <= demand <= std.position_max
            or dv > std.max_profile_counts_s
            or dv < -std.max_profile_counts_s
            or abs(axis.velocity_counts_s) > std.max_speed_counts_s
        ) and self.state is State.OPERATION_ENABLED:
            code = std.violation(demand, dv, axis.velocity_counts_s)
            if code is not None:
                logger.warning(
                    "limit 0x%04X: demand %.0f counts at %.0f counts/s (0x607F %.0f), "
                    "velocity actual %.0f counts/s (0x6080 %.0f counts/s)",
                    code,
                    demand,
                    dv,
                    std.max_profile_counts_s,
                    axis.velocity_counts_s,
                    std.max_speed_counts_s,
                )
                self.limit_violated(code)

    def cycle(self) -> float:
        """Compute one cycle of the active mode (power stage on); returns its demand [counts].
        The table mode here; the CSP drive adds cyclic synchronous position."""
        axis = self.axis
        demand = axis.demand_counts
        axis.advance(1)
        if self.program.active:
            self.program.after_cycle()
        return demand

    def limit_violated(self, code: int) -> None:
        """A 0x607D / 0x607F / 0x6080 limit was violated: the reaction of the options."""
        self.internal_limit = True
        logger.info("Limit violated (0x%04X): %s", code, self.options.limit_reaction)
        if self.options.limit_reaction == "fault":
            self.fault(code)
        else:
            self.set_state(State.QUICK_STOP_ACTIVE)

    # ---------------------------------------------------------------- state, faults, EMCY
    def set_state(self, state: State) -> None:
        """Enter ``state``: enable/disable the axis, stop a program on leaving."""
        if state is self.state:
            return
        logger.info("CiA 402: %s -> %s", self.state.name, state.name)
        if state is not State.OPERATION_ENABLED:
            self.program.abort()
        if state is State.OPERATION_ENABLED:
            self.internal_limit = False
        self.axis.enabled = state in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE)
        self._last_demand = self.axis.demand_counts
        self.state = state

    def fault(self, code: int, register: int | None = None) -> None:
        """Enter Fault with ``code`` in 0x603F and send an EMCY (error register ``register``;
        default generic, plus communication for 0x8130)."""
        if self.state is State.FAULT:
            return
        self.program.abort()
        self.error_code = code
        self.axis.enabled = False
        self.state = State.FAULT
        logger.info("Fault 0x%04X, EMCY sent", code)
        if register is None:
            register = 0x01 | (0x10 if code == COMMUNICATION_ERROR_CODE else 0)
        self.emcy(code, register)

    def emcy(self, code: int, register: int) -> None:
        if self.network is not None:
            self.node.emcy.send(code, register=register)

    def network_send(self, can_id: int, data: bytes) -> None:
        """Send a frame (no-op off the World)."""
        if self.network is not None:
            self.network.send_message(can_id, data)

    @property
    def statusword(self) -> int:
        """0x6041 from the state, the program, limits and the following error."""
        with self.lock:
            return self.status_bits()

    def status_bits(self) -> int:
        """0x6041: state, remote, target reached (power on, no program), internal limit,
        following error."""
        word = self.state.value | SW_REMOTE
        if self.power_on() and not self.program.running:
            word |= SW_TARGET_REACHED
        if self.internal_limit:
            word |= SW_INTERNAL_LIMIT
        if self.error_code == FOLLOWING_ERROR_CODE:
            word |= SW_FOLLOWING_ERROR
        return word

    # ---------------------------------------------------------------- objects, modes
    def object_handlers(self) -> tuple[dict[int, Reader], dict[int, Writer]]:
        """``(readers, writers)`` by index (``sim/drive_objects.py``)."""
        return self.objects.handlers()

    def supported_modes(self) -> int:
        """0x6502 (the table drive: the manufacturer program table only)."""
        return TABLE_MODE_BIT

    def accepts_mode(self, mode: int) -> bool:
        """Whether 0x6060 may be set to ``mode``."""
        return mode == PROGRAM_MODE

    def mode_changed(self) -> None:
        """Hook: 0x6061 has just followed 0x6060."""

    @property
    def table(self) -> Any:
        """The program table loaded (int32 array, ``program.table``)."""
        return self.program.table

    def gains(self) -> dict[str, float]:
        """The gains in force (SimAxis attribute -> value), read without the bus."""
        with self.lock:
            return self.objects.gains()

    def preset_gains(self, values: dict[str, float], store: bool = True) -> None:
        """Set gains directly (SimAxis attribute names, e.g. ``{"kaff": 1.0}``) as an earlier
        commissioning left them; ``store``: also in the non-volatile store."""
        with self.lock:
            self.objects.preset_gains(values, store)

    # ---------------------------------------------------------------- supervision
    def communication(self) -> None:
        """A frame from the master arrived (SDO request; the CSP drive adds SYNC and RPDO)."""
        self.supervision.communication()

    # ---------------------------------------------------------------- injected faults
    def moments(self, fired: list[str]) -> None:
        """Act on injected moments that fired."""
        for name in fired:
            if name == "reset":
                logger.info("Injected reset")
                self.timers.set("injected reset", self.now(), self._power_cycle)
            elif name == "fault":
                logger.info("Injected following error")
                self.fault(FOLLOWING_ERROR_CODE)
            elif name == "load step":
                torque = self.faults.plan.load_step_nm
                logger.info("Injected load step of %g N·m", torque)
                self.axis.plant.add_load(torque)
            elif name.startswith("emcy "):
                e = self.faults.plan.emcys[int(name.split()[1])]
                logger.info("Injected EMCY 0x%04X (register 0x%02X)", e.code, e.register)
                if e.fault:
                    self.fault(e.code, e.register)
                else:
                    self.emcy(e.code, e.register)

    def _on_request_frame(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self.communication()

    # ---------------------------------------------------------------- NMT
    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """NMT reset node (0x81) = power cycle, reset communication (0x82) = boot-up again."""
        if len(data) < 2 or data[1] not in (0, self.node.id):
            return
        if data[0] == 0x81:
            self._power_cycle()
        elif data[0] == 0x82:
            self._reset_communication()

    def _reset_communication(self) -> None:
        self.reset_communication()
        self.storage.load_communication()
        self.subscribe()
        self._boot()
