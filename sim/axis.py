"""One simulated drive: :class:`SimAxis` = config + :class:`Plant` + :class:`Controller`.

This is the interface the CANopen node (``sim/node.py``) calls. Virtual time: nothing happens
between calls; :meth:`SimAxis.advance` computes cycles as fast as it can (the node paces them if
it wants real time). Not thread-safe: the caller serialises access.

API (drive units: counts, current counts, counts/s)::

    axis = SimAxis(config: SimConfig, seed: int | None = None)

    # gains and limits, mutable floats, effective from the next cycle
    axis.kp, axis.ki, axis.kd                   # current counts per count, per count·s, per count/s
    axis.kaff, axis.kb                          # per [sim] kaff_input / kb_input unit
    axis.kfff, axis.kc                          # current counts
    axis.ff_lead_cycles                         # feedforward lead, cycles (>= 0)
    axis.current_limit_counts                   # command saturation, current counts
    axis.following_error_counts                 # following-error window, counts
    axis.following_error_timeout_cycles         # int, cycles beyond the window before 0x8611
    axis.enabled                                # bool, see below

    axis.start_program(table_lsb, channels, record_samples, after_end=False) -> None
    axis.advance(n_cycles) -> bool              # True while the program is still running
    axis.hold(n_cycles) -> None                 # advance with no program (holds the demand)
    axis.follow(demand, ff) -> None             # one cycle, external demand + feedforward (CSP)
    axis.stop_program() -> None                 # status 3, the demand stays where it was
    axis.clear_fault() -> None                  # fault reset
    axis.recording() -> np.ndarray              # float32, shape (count, n_channels)
    axis.samples() -> np.ndarray                # the same in float64 (what the recorder packs)

    # read-only
    axis.position_counts -> int                 # encoder value (floor), counts
    axis.velocity_counts_s -> float             # backward difference, counts/s
    axis.current_counts -> float                # measured current, current counts
    axis.current_command_counts -> float        # last command, current counts
    axis.fault_code -> int                      # 0 or 0x8611 (following error)
    axis.cycle -> int                           # cycles computed since construction
    axis.program_status -> int                  # 0 idle, 1 running, 2 done, 3 aborted
    axis.program_position -> int                # table entries played
    axis.program_length -> int                  # entries in the last table
    axis.recording_count -> int                 # samples recorded

Cycle k (docs/drive-interface.md): sample ``p_act[k]`` (encoder), ``v[k] = (p_act[k] -
p_act[k-1])*Fs`` and ``i_meas[k]``; read ``p_des[k]``; ``u[k] = PID + FF`` (saturated); record
``(p_des, p_act, v, u, i_meas, p_des - p_act)[k]``; the plant integrates ``u[k]`` over the
cycle. The
read-only properties give what cycle k would sample right now.

Enabled / disabled: the axis has a holding brake. Disabling (or a fault) switches the power
stage off: the current is 0 at once, the brake stops the axis at once and holds it (its position
does not change, also with ``Ma`` > friction), the PID is reset. This takes effect when it is
set, even if no cycle is computed before the next enable. Enabling releases the brake and holds
the demand at the present encoder value, with the integrator cleared and the derivative seeded
so there is no kick; the axis is then under PID + ``Kc`` (with ``Ma`` and friction acting).
Disabling during a program aborts it (status 3). Time passes only in :meth:`advance` /
:meth:`hold`: a caller that wants the axis to hold between programs must call them.

Programs: ``table_lsb`` is int32 in ``program_lsb_per_count`` LSBs per count, relative to the
present demand (where the axis is held: the encoder value at enabling, or the end of the
previous program). One entry per cycle; at the end the demand stays at the last entry and the
status becomes 2. The recorder (``record_samples > 0``) records from the program's first cycle
until it has ``record_samples`` samples or the program ends (count = cycles played; with
``after_end`` it goes on recording while the axis holds the last entry, until it has
``record_samples``; a stop, a fault or disabling ends it), the channels of the bit mask
``channels`` in bit order: bit0 position demand [counts], bit1 position actual [counts], bit2
velocity actual [counts/s], bit3 current command [current counts], bit4 current actual [current
counts], bit5 position error (demand - actual) [counts]. A following error (``|e| >
following_error_counts`` while enabled) sets ``fault_code = 0x8611``, aborts the program
(status 3; the faulting cycle is recorded with command 0) and stops the axis as if disabled
until :meth:`clear_fault`.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from .config import SimConfig
from .controller import Controller, ControllerGain
from .plant import Plant

FAULT_FOLLOWING_ERROR = 0x8611

PROGRAM_IDLE = 0
PROGRAM_RUNNING = 1
PROGRAM_DONE = 2
PROGRAM_ABORTED = 3

N_CHANNELS = 6


class SimAxis:
    """The simulated drive: controller + axis, advanced in virtual time (module docstring)."""

    kp = ControllerGain()
    ki = ControllerGain()
    kd = ControllerGain()
    kaff = ControllerGain()
    kb = ControllerGain()
    kfff = ControllerGain()
    kc = ControllerGain()
    ff_lead_cycles = ControllerGain()
    current_limit_counts = ControllerGain()
    following_error_counts = ControllerGain()

    def __init__(self, config: SimConfig, seed: int | None = None) -> None:
        self.config = config
        self._plant = Plant(config, seed)
        self._ctrl = Controller(config)
        self._plant.brake = True
        self._enabled = False
        self._fault = 0
        self._cycle = 0
        self._kdt = config.current_counts_per_a
        self._p_prev = self._plant.encoder_counts
        self._u = 0.0
        self._hold = self._p_prev
        #: following-error timeout (0x6066) in cycles: the fault trips when |e| has exceeded
        #: the window for more than this many consecutive cycles (0: at the first)
        self.following_error_timeout_cycles = 0
        self._fe_over = 0
        # program
        self._status = PROGRAM_IDLE
        self._demand: list[float] = []
        self._demand_np: npt.NDArray[np.float64] = np.zeros(0)
        self._pos = 0
        self._ff: list[float] = []
        self._ff_key: tuple[float, ...] | None = None
        # recorder
        self._channels = 0
        self._rec_max = 0
        self._rec: list[float] = []
        self._rec_count = 0
        self._rec_after_end = False  # the recording goes on after the program's end
        self._rec_hold = False  # ... and it has ended: the hold records

    # ----------------------------------------------------------------- state machine
    @property
    def enabled(self) -> bool:
        """Power stage on (CiA 402 Operation Enabled). Setting it has the effects described."""
        return self._enabled

    @enabled.setter
    def enabled(self, value: bool) -> None:
        value = bool(value)
        if value == self._enabled:
            return
        self._enabled = value
        if value:
            self._engage()
        else:
            self._disengage()

    def _engage(self) -> None:
        if self._fault:
            return
        self._hold = self._plant.encoder_counts
        self._ctrl.reset(0.0)
        self._fe_over = 0
        self._plant.brake = False

    def _power_off(self) -> None:
        """Power stage off: no current, the brake stops and holds the axis, PID cleared."""
        self._plant.brake = True
        self._plant.i_a = 0.0
        self._u = 0.0
        self._ctrl.reset(0.0)

    def _disengage(self) -> None:
        self._power_off()
        self._rec_hold = False
        if self._status == PROGRAM_RUNNING:
            self._end_program(PROGRAM_ABORTED)

    def clear_fault(self) -> None:
        """Fault reset: clears ``fault_code``; if still enabled, holds where the axis stands."""
        if not self._fault:
            return
        self._fault = 0
        if self._enabled:
            self._engage()

    # ----------------------------------------------------------------- read-only state
    @property
    def position_counts(self) -> int:
        """Encoder value [counts] (floor of the angle in counts)."""
        return math.floor(self._plant.encoder_counts)

    @property
    def velocity_counts_s(self) -> float:
        """Velocity actual [counts/s]: backward difference of the encoder over the last cycle."""
        return (self._plant.encoder_counts - self._p_prev) * self.config.fs_hz

    @property
    def current_counts(self) -> float:
        """Current actual [current counts] as the sensor measures it (noise included)."""
        return self._plant.current_measured_a * self._kdt

    @property
    def current_command_counts(self) -> float:
        """Current command of the last cycle [current counts]."""
        return self._u

    @property
    def demand_counts(self) -> float:
        """Position demand [counts] (absolute, encoder frame)."""
        if self._status == PROGRAM_RUNNING and self._pos < len(self._demand):
            return self._demand[self._pos]
        return self._hold

    @property
    def fault_code(self) -> int:
        """0, or 0x8611 after a following error (until :meth:`clear_fault`)."""
        return self._fault

    @property
    def cycle(self) -> int:
        """Control cycles computed since construction."""
        return self._cycle

    @property
    def program_status(self) -> int:
        """0 idle, 1 running, 2 done, 3 aborted (fault, stop or disable)."""
        return self._status

    @property
    def program_position(self) -> int:
        """Table entries played so far."""
        return self._pos

    @property
    def program_length(self) -> int:
        """Entries in the table of the last program."""
        return len(self._demand)

    @property
    def recording_count(self) -> int:
        """Samples recorded by the last program."""
        return self._rec_count

    @property
    def plant(self) -> Plant:
        """The simulated axis (SI state; for tests and diagnostics)."""
        return self._plant

    # ----------------------------------------------------------------- programs
    def start_program(
        self,
        table_lsb: npt.ArrayLike,
        channels: int = 0,
        record_samples: int = 0,
        after_end: bool = False,
    ) -> None:
        """Start playing ``table_lsb`` from the present demand; record if ``record_samples``
        (``after_end``: also while holding the last entry, until ``record_samples``).

        Raises :class:`RuntimeError` if not enabled or in fault, :class:`ValueError` for an
        empty or too long table, a bad channel mask or recorder length.
        """
        if not self._enabled or self._fault:
            raise RuntimeError("program start needs Operation Enabled and no fault")
        table = np.asarray(table_lsb)
        if table.ndim != 1 or table.size == 0:
            raise ValueError(f"program table must be a non-empty 1-D array (shape {table.shape})")
        if table.size > self.config.program_max_samples:
            raise ValueError(
                f"program table ({table.size} entries) longer than program_max_samples "
                f"(={self.config.program_max_samples})"
            )
        if not 0 <= int(channels) < 1 << N_CHANNELS:
            raise ValueError(f"recorder channels (={channels!r}) must be a 6-bit mask")
        if not 0 <= int(record_samples) <= self.config.recorder_max_samples:
            raise ValueError(
                f"recorder length (={record_samples!r}) must be in "
                f"0..{self.config.recorder_max_samples}"
            )
        rel = table.astype(np.int32).astype(np.float64) / self.config.program_lsb_per_count
        self._demand_np = rel + self._hold
        self._demand = self._demand_np.tolist()
        self._ff_key = None
        self._pos = 0
        self._status = PROGRAM_RUNNING
        self._channels = int(channels)
        self._rec_max = int(record_samples)
        self._rec = []
        self._rec_count = 0
        self._rec_after_end, self._rec_hold = bool(after_end), False

    @property
    def recording_after_end(self) -> bool:
        """The program has ended and the recorder still records (``after_end``)."""
        return self._rec_hold and self._rec_count < self._rec_max

    def stop_program(self) -> None:
        """Stop a running program (status 3); the demand stays at the last entry played."""
        if self._status == PROGRAM_RUNNING:
            self._end_program(PROGRAM_ABORTED)

    def _end_program(self, status: int) -> None:
        if self._pos > 0:
            self._hold = self._demand[self._pos - 1]
        self._status = status
        self._rec_hold = status == PROGRAM_DONE and self._rec_after_end

    def samples(self) -> npt.NDArray[np.float64]:
        """The recorded samples, shape ``(count, n_channels)``, channels in bit order."""
        data = np.asarray(self._rec, dtype=np.float64).reshape(-1, N_CHANNELS)
        cols = [c for c in range(N_CHANNELS) if self._channels >> c & 1]
        return np.ascontiguousarray(data[:, cols])

    def recording(self) -> npt.NDArray[np.float32]:
        """:meth:`samples` in float32 (the recorder's REAL32 layout)."""
        return self.samples().astype(np.float32)

    def _feedforward(self) -> list[float]:
        c = self._ctrl
        key = (c.kaff, c.kb, c.kfff, c.kc, c.ff_lead_cycles)
        if key != self._ff_key:
            self._ff = c.feedforward(self._demand_np).tolist()
            self._ff_key = key
        return self._ff

    # ----------------------------------------------------------------- time
    def hold(self, n_cycles: int) -> None:
        """Advance ``n_cycles`` cycles (holding the demand when no program is running)."""
        self.advance(n_cycles)

    def advance(self, n_cycles: int) -> bool:
        """Compute ``n_cycles`` control cycles; True while a program is still running."""
        n = int(n_cycles)
        if n < 0:
            raise ValueError(f"n_cycles (={n_cycles!r}) must be >= 0")
        while n > 0:
            if not self._enabled or self._fault:
                self._run_off(n)
                n = 0
            elif self._status == PROGRAM_RUNNING:
                n -= self._run_program(n)
            else:
                n -= self._run_hold(n)
        return self._status == PROGRAM_RUNNING

    def _run_off(self, n: int) -> None:
        """Disabled or in fault: command 0, brake on."""
        plant = self._plant
        plant.brake = True
        for _ in range(n):
            self._p_prev = plant.encoder_counts
            plant.step(0.0)
        self._u = 0.0
        self._cycle += n

    def _run_hold(self, n: int) -> int:
        """Enabled, no program: hold ``self._hold``. Returns the cycles done (< n on a fault)."""
        plant = self._plant
        ctrl = self._ctrl
        step = plant.step
        command = ctrl.command
        cpr = self.config.counts_per_rad
        quantise = self.config.quantise_encoder
        inv_kdt = 1.0 / self._kdt
        fe = ctrl.following_error_counts
        fe_cycles = self.following_error_timeout_cycles
        over = self._fe_over
        pd = self._hold
        ff = ctrl.kc
        u = self._u
        # the recorder goes on after a program's end (after_end): these cycles are recorded
        n_rec = min(n, self._rec_max - self._rec_count) if self._rec_hold else 0
        rec, fs, kdt = self._rec, self.config.fs_hz, self._kdt
        for j in range(n):
            p = plant.theta_rad * cpr
            if quantise:
                p = float(math.floor(p))
            p_prev, self._p_prev = self._p_prev, p
            e = pd - p
            if e > fe or e < -fe:
                over += 1
                if over > fe_cycles:
                    step(0.0)
                    self._cycle += j + 1
                    self._rec_count += min(j, n_rec)
                    self._trip()
                    return j + 1
            else:
                over = 0
            u = command(e, ff)
            if j < n_rec:
                rec.extend((pd, p, (p - p_prev) * fs, u, (plant.i_a + plant.noise_a) * kdt, e))
            step(u * inv_kdt)
        self._rec_count += n_rec
        self._fe_over = over
        self._u = u
        self._cycle += n
        return n

    def _run_program(self, n: int) -> int:
        """Enabled, program running. Returns the cycles done (program end or fault: fewer)."""
        plant = self._plant
        ctrl = self._ctrl
        step = plant.step
        command = ctrl.command
        fs = self.config.fs_hz
        cpr = self.config.counts_per_rad
        quantise = self.config.quantise_encoder
        kdt = self._kdt
        inv_kdt = 1.0 / kdt
        fe = ctrl.following_error_counts
        fe_cycles = self.following_error_timeout_cycles
        over = self._fe_over
        demand = self._demand
        ffl = self._feedforward()
        k0 = self._pos
        n = min(n, len(demand) - k0)
        rec = self._rec
        n_rec = min(n, max(self._rec_max - self._rec_count, 0))
        p_prev = self._p_prev
        u = self._u
        done = n
        for j in range(n):
            k = k0 + j
            p = plant.theta_rad * cpr
            if quantise:
                p = float(math.floor(p))
            pd = demand[k]
            e = pd - p
            if (e > fe or e < -fe) and over >= fe_cycles:
                u = 0.0
                if j < n_rec:
                    im = (plant.i_a + plant.noise_a) * kdt
                    rec.extend((pd, p, (p - p_prev) * fs, 0.0, im, e))
                p_prev = p
                step(0.0)
                done = j + 1
                self._rec_count += min(done, n_rec)
                self._pos = k + 1
                self._p_prev = p_prev
                self._u = 0.0
                self._cycle += done
                self._trip()
                return done
            over = over + 1 if e > fe or e < -fe else 0
            u = command(e, ffl[k])
            if j < n_rec:
                im = (plant.i_a + plant.noise_a) * kdt
                rec.extend((pd, p, (p - p_prev) * fs, u, im, e))
            p_prev = p
            step(u * inv_kdt)
        self._fe_over = over
        self._rec_count += n_rec
        self._pos = k0 + n
        self._p_prev = p_prev
        self._u = u
        self._cycle += n
        if self._pos >= len(demand):
            self._end_program(PROGRAM_DONE)
        return done

    def follow(self, demand_counts: float, ff_counts: float) -> None:
        """One cycle with an external demand (CSP): ``demand_counts`` [counts, encoder frame]
        and feedforward ``ff_counts`` [current counts] given by the caller instead of a table.

        No program may run (:class:`RuntimeError`). Disabled or in fault: a power-off cycle.
        The demand becomes the one the axis holds afterwards; the following-error check is
        the one of a program cycle (window, timeout, fault 0x8611).
        """
        if self._status == PROGRAM_RUNNING:
            raise RuntimeError("follow() while a table program runs")
        if not self._enabled or self._fault:
            self._run_off(1)
            return
        plant = self._plant
        p = plant.theta_rad * self.config.counts_per_rad
        if self.config.quantise_encoder:
            p = float(math.floor(p))
        self._p_prev = p
        self._hold = demand_counts
        e = demand_counts - p
        ctrl = self._ctrl
        fe = ctrl.following_error_counts
        if e > fe or e < -fe:
            self._fe_over += 1
            if self._fe_over > self.following_error_timeout_cycles:
                plant.step(0.0)
                self._cycle += 1
                self._trip()
                return
        else:
            self._fe_over = 0
        u = ctrl.command(e, ff_counts)
        plant.step(u / self._kdt)
        self._u = u
        self._cycle += 1

    def _trip(self) -> None:
        """Following error: fault 0x8611, program aborted, axis stopped (brake)."""
        self._fault = FAULT_FOLLOWING_ERROR
        self._rec_hold = False
        self._power_off()
        if self._status == PROGRAM_RUNNING:
            self._end_program(PROGRAM_ABORTED)
