"""The simulated drive on the bus: a :class:`canopen.LocalNode` serving ``feed_drive.eds``.

:class:`SimDrive` is the CANopen side of the simulated servo drive (the contract is
``docs/drive-interface.md``). It owns

- a :class:`canopen.LocalNode` whose SDO server is a
  :class:`~canfftune_sim.sdo_block.BlockSdoServer`
  (block transfer with CRC, writes refused at the initiate request, range checks);
- a :class:`~canfftune_sim.axis.SimAxis` (plant + controller), mapped to the gain objects
  0x2000/0x2001/0x2002/0x6065 and to the actual values 0x6064/0x606C/0x6078;
- the CiA 402 state machine (``sim/cia402.py``) on 0x6040/0x6041, 0x603F + EMCY on a
  following error;
- the program table (0x2010, 0x2011) and the recorder (0x2020, 0x2021);
- 0x1010 store parameters: a "non-volatile" copy of the gains that survives :meth:`power_cycle`;
- optionally a communication watchdog (``watchdog_s``): no SDO request for that long while the
  power stage is on trips a fault 0x8130 + EMCY, as a drive with a heartbeat consumer or
  life guarding does when its master goes away;
- optionally injected faults (``faults``, see :mod:`canfftune_sim.faults`); :meth:`wrap_bus`
  puts the frame-level ones between the node and its bus.

Time is virtual: the axis advances only while a program runs, in a background thread, in chunks
of :attr:`SimDrive.chunk_cycles` cycles, as fast as possible (or paced to the wall clock with
``realtime=True``). Between programs no time passes, so a recording depends on the table, the
gains and the seed only, never on thread timing. SDO callbacks (python-can's notifier thread) and
the runner thread share one lock.
"""

from __future__ import annotations

import enum
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Any

import can
import canopen
import numpy as np
from canopen.sdo import SdoAbortedError

from .axis import SimAxis
from .cia402 import (
    SW_FOLLOWING_ERROR,
    SW_REMOTE,
    SW_TARGET_REACHED,
    State,
    next_state,
)
from .config import SimConfig, load_sim_config
from .faults import FOLLOWING_ERROR, READ, WRITE, FaultPlan, FaultState, FaultyBus
from .sdo_block import BlockSdoServer, find_variable, install

logger = logging.getLogger(__name__)

#: The object dictionary served by the simulated drive
EDS_PATH = Path(__file__).with_name("feed_drive.eds")

#: 0x1010:1 "save" signature (CiA 301)
SAVE_SIGNATURE = 0x65766173
#: 0x603F / EMCY code of a following error (CiA 402)
FOLLOWING_ERROR_CODE = 0x8611
#: 0x603F / EMCY code of the communication watchdog (CiA 301: life guard or heartbeat error)
COMMUNICATION_ERROR_CODE = 0x8130
#: the feedforward gains 0x2001:1..4 (what ``FaultPlan.gain_clamp`` / ``stale_reads`` act on)
_FF_GAINS = {(0x2001, 1), (0x2001, 2), (0x2001, 3), (0x2001, 4)}
#: The only mode of operation: manufacturer "program table" mode
PROGRAM_MODE = -1

_ABORT_DEVICE_STATE = 0x08000022
_ABORT_STORE = 0x08000020
_ABORT_OUT_OF_MEMORY = 0x05040005
_ABORT_LENGTH = 0x06070010
_ABORT_INVALID_VALUE = 0x06090030


class ProgramStatus(enum.IntEnum):
    """0x2011:2."""

    IDLE = 0
    RUNNING = 1
    DONE = 2
    ABORTED = 3


class RecorderStatus(enum.IntEnum):
    """0x2020:5."""

    IDLE = 0
    ARMED = 1
    RECORDING = 2
    DONE = 3


# 0x2000..0x2002 and 0x6065: (index, subindex) -> SimAxis attribute. These are what
# 0x1010 "save" stores.
_GAIN_ATTRS: dict[tuple[int, int], str] = {
    (0x2000, 1): "kp",
    (0x2000, 2): "ki",
    (0x2000, 3): "kd",
    (0x2001, 1): "kaff",
    (0x2001, 2): "kb",
    (0x2001, 3): "kfff",
    (0x2001, 4): "kc",
    (0x2001, 5): "ff_lead_cycles",
    (0x2002, 1): "current_limit_counts",
    (0x6065, 0): "following_error_counts",
}

_INT_LIMITS = {0x6064: 2**31 - 1, 0x606C: 2**31 - 1, 0x6078: 2**15 - 1}


def _clip_int(value: float, limit: int) -> int:
    if not math.isfinite(value):
        return limit if value > 0 else -limit - 1
    return int(min(max(round(value), -limit - 1), limit))


class SimDrive:
    """The simulated CANopen servo drive.

    :param config: The simulated hardware (the profile's ``[sim]`` table).
    :param seed: Seed of the axis' noise generator; ``None``: ``config.seed``.
    :param realtime: Pace programs to the wall clock (demos) instead of running them as fast as
        possible.
    :param chunk_cycles: Cycles the runner thread advances per lock acquisition.
    :param eds_path: The object dictionary to serve.
    :param faults: Faults to inject (:mod:`canfftune_sim.faults`); ``None``: none.
    :param watchdog_s: Communication watchdog [s] (wall clock): no SDO request for this long
        while the power stage is on trips fault 0x8130. ``None``: no watchdog.

    Use :meth:`attach` to put it on a :class:`canopen.Network`, :meth:`close` (or ``with``) to
    stop its thread and take it off the network.
    """

    def __init__(
        self,
        config: SimConfig,
        seed: int | None = None,
        realtime: bool = False,
        *,
        chunk_cycles: int = 100,
        eds_path: str | Path = EDS_PATH,
        faults: FaultPlan | None = None,
        watchdog_s: float | None = None,
    ) -> None:
        if chunk_cycles < 1:
            raise ValueError(f"chunk_cycles (={chunk_cycles}) must be >= 1")
        if watchdog_s is not None and not watchdog_s > 0:
            raise ValueError(f"watchdog_s (={watchdog_s}) must be > 0 or None")
        self.config = config
        self.seed = seed
        self.realtime = realtime
        self.chunk_cycles = chunk_cycles
        self._lock = threading.RLock()
        self._runner: threading.Thread | None = None
        self._run_id = 0
        self._wake = threading.Event()
        self._idle = threading.Event()
        self._idle.set()
        self._closed = False
        #: the "non-volatile" store: SimAxis attribute -> value, written by 0x1010:1 "save"
        self._nv_store: dict[str, float] = {}
        #: the injected faults: plan and counters (``faults.injected``)
        self.faults = FaultState(faults or FaultPlan(), config.node_id)
        self.watchdog_s = watchdog_s
        self._last_request = time.monotonic()
        self._watchdog: threading.Thread | None = None
        self._watch_stop = threading.Event()
        self._helpers: list[threading.Thread] = []
        #: stale reads left per feedforward gain: (index, subindex) -> (old value, reads left)
        self._stale: dict[tuple[int, int], tuple[float, int]] = {}
        #: every SDO request that reached the drive, in order: (op, index, subindex, value or
        #: None); for tests that check what the tool did when
        self.requests: deque[tuple[str, int, int, Any]] = deque(maxlen=100_000)

        self.node = canopen.LocalNode(config.node_id, str(eds_path))
        self.sdo: BlockSdoServer = install(self.node)
        od = self.node.object_dictionary
        # the ranges that depend on the simulated hardware
        limit = find_variable(od, 0x2002, 1)  # REAL32: canopen types .max as int, a float works
        limit.max = config.current_limit_a * config.current_counts_per_a  # type: ignore[assignment]
        find_variable(od, 0x2020, 2).max = config.recorder_max_samples
        self.sdo.download_checks.append(self._check_download)
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        self._reset()

    @classmethod
    def from_profile(
        cls, path: str | Path, seed: int | None = None, realtime: bool = False
    ) -> SimDrive:
        """A drive simulating the ``[sim]`` table of the profile TOML file at ``path``."""
        return cls(load_sim_config(path), seed=seed, realtime=realtime)

    # ---------------------------------------------------------------- life cycle
    def _reset(self) -> None:
        """Power-on state: EDS/config defaults, then the stored parameters."""
        self.axis = SimAxis(self.config, seed=self.seed)
        for attr, value in self._nv_store.items():
            setattr(self.axis, attr, value)
        self.axis.enabled = False
        self.node.data_store.clear()
        self.state = State.SWITCH_ON_DISABLED
        self.controlword = 0
        self.error_code = 0
        self.mode = PROGRAM_MODE
        self.table = np.zeros(0, dtype="<i4")
        self.program_status = ProgramStatus.IDLE
        self.recorder_channels = 0x1F
        self.recorder_length = self.config.recorder_max_samples
        self.recorder_trigger = 1
        self.recorder_status = RecorderStatus.IDLE
        self._recording: np.ndarray | None = None  # the last finished recording

    def wrap_bus(self, bus: can.BusABC) -> can.BusABC:
        """The bus to build the drive's network on: ``bus`` itself, or a
        :class:`~canfftune_sim.faults.FaultyBus` around it if the plan injects frame faults."""
        return FaultyBus(bus, self.faults) if self.faults.plan.on_frames else bus

    def attach(self, network: canopen.Network) -> None:
        """Put the drive on ``network`` (its SDO server and NMT slave) and send a boot-up."""
        network.add_node(self.node)
        network.subscribe(0, self._on_nmt)
        network.subscribe(self.sdo.rx_cobid, self._on_request_frame)
        self._last_request = time.monotonic()
        fault = self.faults.plan.fault
        if fault is not None and fault.immediate:  # faulted before anyone talks to it
            with self._lock:
                self.faults.count("fault")
                self._fault(FOLLOWING_ERROR)
        if self.watchdog_s is not None and self._watchdog is None:
            self._watch_stop.clear()
            self._watchdog = threading.Thread(
                target=self._watch, name=f"SimDrive-{self.node.id}-watchdog", daemon=True
            )
            self._watchdog.start()
        self._boot()

    def detach(self) -> None:
        """Take the drive off its network (no-op if not attached)."""
        if self.node.has_network():
            network = self.node.network
            self.node.nmt.stop_heartbeat()
            network.unsubscribe(0, self._on_nmt)
            network.unsubscribe(self.sdo.rx_cobid, self._on_request_frame)
            if network.nodes.get(self.config.node_id) is self.node:
                del network[self.config.node_id]
            else:
                self.node.remove_network()

    def _boot(self) -> None:
        if self.node.has_network():
            self.node.nmt.send_command(0x81)  # INITIALISING: sends the boot-up message
            self.node.nmt.send_command(0x80)  # then PRE-OPERATIONAL

    def power_cycle(self) -> None:
        """Switch the drive off and on: all but the stored parameters back to their defaults.

        Stops a running program, resets the axis (same seed), the state machine, the program
        table and the recorder, and sends a boot-up message.
        """
        if self._closed:
            return
        self._stop_runner()
        with self._lock:
            self._reset()
        self._boot()

    def close(self) -> None:
        """Stop the runner thread and take the drive off the network. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop_runner()
        self._watch_stop.set()
        if self._watchdog is not None:
            self._watchdog.join()
            self._watchdog = None
        for helper in self._helpers:
            helper.join()
        self.detach()

    def __enter__(self) -> SimDrive:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Wait until no program runs; ``False`` if ``timeout`` [s] expired first."""
        return self._idle.wait(timeout)

    def preset_gains(self, values: dict[str, float], store: bool = True) -> None:
        """Set gains directly (SimAxis attribute names, e.g. ``{"kaff": 1.0}``) as an earlier
        commissioning left them; ``store``: also in the non-volatile store."""
        with self._lock:
            for attr, value in values.items():
                setattr(self.axis, attr, float(value))
            if store:
                self._nv_store = {a: float(getattr(self.axis, a)) for a in _GAIN_ATTRS.values()}

    def gains(self) -> dict[str, float]:
        """The gains in force (SimAxis attribute -> value), read without the bus."""
        with self._lock:
            return {attr: float(getattr(self.axis, attr)) for attr in _GAIN_ATTRS.values()}

    # ---------------------------------------------------------------- injected faults
    def _background(self, target: Callable[[], None]) -> None:
        thread = threading.Thread(
            target=target, name=f"SimDrive-{self.node.id}-helper", daemon=True
        )
        self._helpers.append(thread)
        thread.start()

    def _moments(self, fired: list[str]) -> None:
        """Act on injected moments that fired (lock held)."""
        for name in fired:
            if name == "reset":
                logger.info("Injected reset")
                self._background(self.power_cycle)
            elif name == "fault":
                logger.info("Injected following error")
                self._fault(FOLLOWING_ERROR)

    def _access(self, index: int, subindex: int, op: str) -> None:
        """An SDO request reached the drive: injected aborts and moments (lock held)."""
        code, fired = self.faults.access(index, subindex, op)
        self._moments(fired)
        if "silent" in fired:
            raise SdoAbortedError(0x08000000)  # never sent: the node is silent now
        if code is not None:
            raise SdoAbortedError(code)

    def _on_request_frame(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self._last_request = time.monotonic()

    def _watch(self) -> None:
        """The communication watchdog thread (``watchdog_s``)."""
        assert self.watchdog_s is not None
        while not self._watch_stop.wait(self.watchdog_s / 5):
            with self._lock:
                if self.state in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE) and (
                    time.monotonic() - self._last_request > self.watchdog_s
                ):
                    logger.info("Communication watchdog: no request for %.3g s", self.watchdog_s)
                    self._fault(COMMUNICATION_ERROR_CODE)

    # ---------------------------------------------------------------- statusword
    @property
    def statusword(self) -> int:
        """0x6041 from the state, the program and the following error."""
        with self._lock:
            word = self.state.value | SW_REMOTE
            if self.state in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE) and (
                self.program_status is not ProgramStatus.RUNNING
            ):
                word |= SW_TARGET_REACHED
            if self.error_code == FOLLOWING_ERROR_CODE:
                word |= SW_FOLLOWING_ERROR
            return word

    def _set_state(self, state: State) -> None:
        """Enter ``state`` (lock held): enable/disable the axis, stop a program on leaving."""
        if state is self.state:
            return
        logger.info("CiA 402: %s -> %s", self.state.name, state.name)
        if state is not State.OPERATION_ENABLED:
            self._abort_program()
        self.axis.enabled = state in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE)
        self.state = state

    def _fault(self, code: int) -> None:
        """Enter Fault with ``code`` in 0x603F and send an EMCY (lock held)."""
        self._abort_program()
        self.error_code = code
        self.axis.enabled = False
        self.state = State.FAULT
        logger.info("Fault 0x%04X, EMCY sent", code)
        if self.node.has_network():
            self.node.emcy.send(code, register=0x01)

    # ---------------------------------------------------------------- program + recorder
    def _start_program(self) -> None:
        """0x2011:1 = 1 (lock held)."""
        if (
            self.state is not State.OPERATION_ENABLED
            or len(self.table) == 0
            or self.program_status is ProgramStatus.RUNNING
        ):
            raise SdoAbortedError(_ABORT_DEVICE_STATE)
        record = self.recorder_status is RecorderStatus.ARMED and self.recorder_trigger == 1
        channels = self.recorder_channels if record else 0
        samples = self.recorder_length if record else 0
        self.axis.start_program(self.table, channels, samples)
        self.program_status = ProgramStatus.RUNNING
        if record:
            self.recorder_status = RecorderStatus.RECORDING
            self._recording = None
        self._run_id += 1
        self._wake = threading.Event()
        self._idle.clear()
        self._runner = threading.Thread(
            target=self._run,
            args=(self._run_id, self._wake),
            name=f"SimDrive-{self.node.id}-program",
            daemon=True,
        )
        self._runner.start()

    def _abort_program(self) -> None:
        """Stop a running program: status 3, the recorder keeps what it has (lock held)."""
        if self.program_status is ProgramStatus.RUNNING:
            self.program_status = ProgramStatus.ABORTED
            self._wake.set()
            self.axis.stop_program()
            self._finish_recording()

    def _finish_recording(self) -> None:
        if self.faults.plan.recorder_stall is not None:
            if self.recorder_status is RecorderStatus.RECORDING:
                self.faults.count("stall")  # injected: the recorder never reports done
            return
        if self.recorder_status is RecorderStatus.RECORDING:
            self._recording = np.array(self.axis.recording(), dtype="<f4", copy=True)
            self.recorder_status = RecorderStatus.DONE

    def _recorder_count(self) -> int:
        if self.recorder_status is RecorderStatus.RECORDING:
            stall = self.faults.plan.recorder_stall
            count = int(self.axis.recording_count)
            return count if stall is None else min(count, stall)
        if self.recorder_status is RecorderStatus.DONE and self._recording is not None:
            return int(len(self._recording))
        return 0

    def _recorder_data(self) -> bytes:
        if self.recorder_status is RecorderStatus.RECORDING:
            return np.asarray(self.axis.recording(), dtype="<f4").tobytes()
        if self.recorder_status is RecorderStatus.DONE and self._recording is not None:
            return self._recording.tobytes()
        return b""

    def _run(self, run_id: int, wake: threading.Event) -> None:
        """The runner thread of program ``run_id``: advance the axis in chunks until it ends.

        Each chunk is computed with the lock held, so the axis sees the same sequence of
        ``advance`` calls whatever the thread timing; ``realtime`` only adds waits between chunks.
        """
        t0 = time.perf_counter()
        cycles = 0
        period_s = 1.0 / self.config.fs_hz
        try:
            while True:
                if self.realtime:
                    # compute a chunk once the wall clock has reached its end: the axis is
                    # never ahead of real time (and at most one chunk behind)
                    delay = t0 + (cycles + self.chunk_cycles) * period_s - time.perf_counter()
                    if delay > 0:
                        wake.wait(delay)
                with self._lock:
                    if run_id != self._run_id or self.program_status is not ProgramStatus.RUNNING:
                        break
                    running = self.axis.advance(self.chunk_cycles)
                    cycles += self.chunk_cycles
                    self._moments(self.faults.cycle(int(self.axis.program_position)))
                    if self.program_status is not ProgramStatus.RUNNING:
                        break  # an injected fault stopped it
                    if self.recorder_status is RecorderStatus.RECORDING and (
                        self.axis.recording_count >= self.recorder_length
                    ):
                        self._finish_recording()
                    if self.axis.fault_code:
                        self._fault(int(self.axis.fault_code))
                        break
                    if not running:
                        self.program_status = ProgramStatus.DONE
                        self._finish_recording()
                        break
                if not self.realtime:
                    time.sleep(0)  # let the SDO server take the lock between chunks
        except Exception:
            logger.exception("Program runner failed")
            with self._lock:
                if run_id == self._run_id and self.program_status is ProgramStatus.RUNNING:
                    self.program_status = ProgramStatus.ABORTED
                    self._finish_recording()
        finally:
            with self._lock:
                if run_id == self._run_id:
                    self._idle.set()

    def _stop_runner(self) -> None:
        """Stop a running program and wait for its thread (not holding the lock)."""
        with self._lock:
            self._abort_program()
            self._run_id += 1
            self._idle.set()
            runner, self._runner = self._runner, None
        if runner is not None and runner is not threading.current_thread():
            runner.join()

    # ---------------------------------------------------------------- SDO callbacks
    def _check_download(self, index: int, subindex: int, size: int | None) -> None:
        """At the initiate request of a write: injected faults, refuse a table that cannot
        fit."""
        with self._lock:
            self.requests.append((WRITE, index, subindex, None))
            self._access(index, subindex, WRITE)
        if index == 0x2010 and size is not None:
            if size > 4 * self.config.program_max_samples:
                raise SdoAbortedError(_ABORT_OUT_OF_MEMORY)

    def _on_read(self, index: int, subindex: int, od: Any) -> Any:
        with self._lock:
            self.requests.append((READ, index, subindex, None))
            self._access(index, subindex, READ)
            if index == 0x606C and self.faults.plan.velocity_counts_s is not None:
                self.faults.count("velocity")
                return int(self.faults.plan.velocity_counts_s)
            reader = self._readers.get(index)
            return None if reader is None else reader(self, subindex)

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        with self._lock:
            value = od.decode_raw(data) if od.data_type != 0x0F else data
            if od.data_type != 0x0F:
                self.requests.append(("value", index, subindex, value))
            writer = self._writers.get(index)
            if writer is not None:
                writer(self, subindex, value)

    # readers: (self, subindex) -> value or None (None: EDS default / last written)
    def _read_identity(self, subindex: int) -> int | None:
        c = self.config
        return {1: c.vendor_id, 2: c.product_code, 3: c.revision, 4: c.serial}.get(subindex)

    def _read_gain(self, index: int, subindex: int) -> float | None:
        attr = _GAIN_ATTRS.get((index, subindex))
        stale = self._stale.get((index, subindex))
        if stale is not None and stale[1] > 0:
            self._stale[(index, subindex)] = (stale[0], stale[1] - 1)
            self.faults.count("stale")
            return stale[0]
        return None if attr is None else float(getattr(self.axis, attr))

    def _read_program(self, subindex: int) -> int | None:
        if subindex == 1:
            return int(self.program_status is ProgramStatus.RUNNING)
        if subindex == 2:
            return int(self.program_status)
        if subindex == 3:
            return len(self.table)
        if subindex == 4:
            return int(self.axis.program_position) if self.program_status else 0
        return None

    def _read_recorder(self, subindex: int) -> int | None:
        values = {
            1: self.recorder_channels,
            2: self.recorder_length,
            3: self.recorder_trigger,
            4: int(self.recorder_status in (RecorderStatus.ARMED, RecorderStatus.RECORDING)),
            5: int(self.recorder_status),
        }
        if subindex == 6:
            return self._recorder_count()
        return values.get(subindex)

    _readers: dict[int, Callable[[SimDrive, int], Any]] = {
        0x1001: lambda s, sub: 0x01 if s.state is State.FAULT else 0x00,
        0x1010: lambda s, sub: 1 if sub == 1 else None,  # 1: saves on command (CiA 301)
        0x1018: _read_identity,
        0x2000: lambda s, sub: s._read_gain(0x2000, sub),
        0x2001: lambda s, sub: s._read_gain(0x2001, sub),
        0x2002: lambda s, sub: s._read_gain(0x2002, sub),
        0x2010: lambda s, sub: s.table.tobytes(),
        0x2011: _read_program,
        0x2020: _read_recorder,
        0x2021: lambda s, sub: s._recorder_data(),
        0x603F: lambda s, sub: s.error_code,
        0x6040: lambda s, sub: s.controlword,
        0x6041: lambda s, sub: s.statusword,
        0x6060: lambda s, sub: s.mode,
        0x6061: lambda s, sub: s.mode,
        0x6064: lambda s, sub: _clip_int(s.axis.position_counts, _INT_LIMITS[0x6064]),
        0x6065: lambda s, sub: int(round(s.axis.following_error_counts)),
        0x606C: lambda s, sub: _clip_int(s.axis.velocity_counts_s, _INT_LIMITS[0x606C]),
        0x6078: lambda s, sub: _clip_int(s.axis.current_counts, _INT_LIMITS[0x6078]),
    }

    # writers: (self, subindex, decoded value or bytes) -> None, raise SdoAbortedError to refuse
    def _write_store(self, subindex: int, value: int) -> None:
        if subindex != 1 or value != SAVE_SIGNATURE:
            raise SdoAbortedError(_ABORT_STORE)
        self._nv_store = {attr: float(getattr(self.axis, attr)) for attr in _GAIN_ATTRS.values()}
        logger.info("Parameters stored: %s", self._nv_store)

    def _write_gain(self, index: int, subindex: int, value: float) -> None:
        attr = _GAIN_ATTRS.get((index, subindex))
        if attr is None:
            return
        plan = self.faults.plan
        if (index, subindex) in _FF_GAINS:
            if plan.stale_reads:
                self._stale[(index, subindex)] = (float(getattr(self.axis, attr)), plan.stale_reads)
            clamp = plan.gain_clamp
            if clamp is not None and abs(value) > clamp:
                self.faults.count("clamp")
                value = math.copysign(clamp, value)
        setattr(self.axis, attr, float(value))

    def _write_controlword(self, subindex: int, value: int) -> None:
        previous, self.controlword = self.controlword, value
        state = next_state(self.state, value, previous)
        if (self.state.name, state.name) in self.faults.plan.refuse:
            self.faults.count("refuse")
            logger.info("Injected: refusing %s -> %s", self.state.name, state.name)
            state = self.state
        if self.state is State.FAULT and state is not State.FAULT:
            self.axis.clear_fault()
            self.error_code = 0
            if self.node.has_network():
                self.node.emcy.reset()
        self._set_state(state)

    def _write_mode(self, subindex: int, value: int) -> None:
        if value != PROGRAM_MODE:
            raise SdoAbortedError(_ABORT_INVALID_VALUE)
        self.mode = value

    def _write_table(self, subindex: int, data: bytes) -> None:
        if len(data) % 4:
            raise SdoAbortedError(_ABORT_LENGTH)
        if len(data) > 4 * self.config.program_max_samples:
            raise SdoAbortedError(_ABORT_OUT_OF_MEMORY)
        if self.program_status is ProgramStatus.RUNNING:
            raise SdoAbortedError(_ABORT_DEVICE_STATE)
        self.table = np.frombuffer(bytes(data), dtype="<i4").copy()

    def _write_program(self, subindex: int, value: int) -> None:
        if subindex != 1:
            return
        if value == 1:
            self._start_program()
        else:
            self._abort_program()

    def _write_recorder(self, subindex: int, value: int) -> None:
        if self.recorder_status is RecorderStatus.RECORDING and subindex in (1, 2, 3):
            raise SdoAbortedError(_ABORT_DEVICE_STATE)
        if subindex == 1:
            self.recorder_channels = value
        elif subindex == 2:
            self.recorder_length = value
        elif subindex == 3:
            self.recorder_trigger = value
        elif subindex == 4:
            if value == 1:
                if self.recorder_status is RecorderStatus.RECORDING:
                    raise SdoAbortedError(_ABORT_DEVICE_STATE)
                self.recorder_status = RecorderStatus.ARMED
            else:
                if self.recorder_status is RecorderStatus.RECORDING:
                    self._finish_recording()
                self.recorder_status = RecorderStatus.IDLE
            self._recording = None

    _writers: dict[int, Callable[[SimDrive, int, Any], None]] = {
        0x1010: _write_store,
        0x2000: lambda s, sub, v: s._write_gain(0x2000, sub, v),
        0x2001: lambda s, sub, v: s._write_gain(0x2001, sub, v),
        0x2002: lambda s, sub, v: s._write_gain(0x2002, sub, v),
        0x2010: _write_table,
        0x2011: _write_program,
        0x2020: _write_recorder,
        0x6040: _write_controlword,
        0x6060: _write_mode,
        0x6065: lambda s, sub, v: s._write_gain(0x6065, 0, v),
    }

    # ---------------------------------------------------------------- NMT
    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """NMT reset node (0x81) = power cycle, reset communication (0x82) = boot-up again."""
        if len(data) < 2 or data[1] not in (0, self.node.id):
            return
        if data[0] == 0x81:
            self._background(self.power_cycle)
        elif data[0] == 0x82:
            self._boot()
