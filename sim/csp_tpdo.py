"""Synchronous TPDOs of the simulated CSP drive: what the loop sampled, and when they leave.

While a synchronous TPDO is valid in NMT Operational, every loop tick keeps its sample (position
actual, velocity actual, current, position demand; the last three ticks). A SYNC at ``ts`` picks
the sample of the last tick at or before ``ts`` (``tpdo_age_cycles`` ticks older as an option),
builds the payload of every TPDO due at this SYNC (type n: every n-th SYNC) and queues it to
leave ``tpdo_delay_s`` after the SYNC (in order). When it is due, a TPDO is not sent if it is
later than the SYNC window 0x1007 after its SYNC, or lost in the transmit queue
(``tpdo_loss``), or dropped/delayed by the test hook ``tpdo_fault``; :attr:`TpdoSender.stats`
counts each outcome.
"""

from __future__ import annotations

import collections
import math
from typing import TYPE_CHECKING, Any

import numpy as np
from canopen.objectdictionary import ODVariable

from .drive_objects import clip_int
from .timers import EPS_S

if TYPE_CHECKING:
    from .csp import SimCspDrive
    from .csp_pdo import Pdo

#: (position actual [counts], velocity actual [counts/s], current [current counts], position
#: demand [counts], torque-producing current [current counts, filtered if the option is set])
Sample = tuple[int, float, float, float, float]


class TpdoSender:
    """The TPDO side of one :class:`~canfftune_sim.csp.SimCspDrive` (module docstring).

    :param seed: Seed of the processing delays and of the transmit losses.
    """

    def __init__(self, drive: SimCspDrive, seed: Any) -> None:
        self.drive = drive
        self._rng = np.random.default_rng(seed)
        self.reset()

    def reset(self) -> None:
        self.samples: collections.deque[Sample] = collections.deque(maxlen=3)
        #: queued TPDOs: (send time, SYNC time, SYNCs since enabling, TPDO, payload)
        self.queue: collections.deque[tuple[float, float, int, Pdo, bytes]] = collections.deque()
        self.delayed: list[tuple[int, bytes]] = []
        self.stats: collections.Counter[str] = collections.Counter()
        self._torque = 0.0

    # ---------------------------------------------------------------- sampling
    def sampling(self) -> bool:
        """True if the loop must keep samples (a synchronous TPDO is valid, Operational)."""
        drive = self.drive
        if drive.options.torque_filter_s is not None:
            return True
        return drive.node.nmt._state == 5 and any(
            p.valid and p.synchronous for p in drive.pdos.tpdo
        )

    def sample(self, p: int, v: float, i: float, demand: float) -> None:
        """The tick that just ran sampled these values."""
        tau = self.drive.options.torque_filter_s
        if tau is None:
            self._torque = i
        else:
            self._torque += (1.0 - math.exp(-self.drive.clock.period_s / tau)) * (i - self._torque)
        self.samples.append((p, v, i, demand, self._torque))

    def _pending(self) -> Sample:
        """What the next tick will sample."""
        axis = self.drive.axis
        i = axis.current_counts
        torque = i if self.drive.options.torque_filter_s is None else self._torque
        return (axis.position_counts, axis.velocity_counts_s, i, axis.demand_counts, torque)

    def sample_at(self, ts: float) -> Sample:
        """The sample of the last tick at or before ``ts`` (``tpdo_age_cycles`` older)."""
        drive = self.drive
        candidates: list[Sample] = []
        if drive.clock.next_s <= ts + EPS_S or not self.samples:
            candidates.append(self._pending())
        candidates.extend(reversed(self.samples))
        return candidates[min(drive.options.tpdo_age_cycles, len(candidates) - 1)]

    def payload(self, pdo: Pdo, sample: Sample) -> bytes:
        """The TPDO's bytes: measured values from ``sample``, the others as SDO reads them."""
        od = self.drive.node.object_dictionary
        out = b""
        for index, sub, _bits in pdo.mapped():
            obj = od[index]
            var = obj if isinstance(obj, ODVariable) else obj[sub]
            value = self._value(index, sub, sample)
            out += bytes(var.encode_raw(value if value is not None else var.default or 0))
        return out

    def _value(self, index: int, sub: int, sample: Sample) -> Any:
        std = self.drive.std
        p, v, i, demand, torque = sample
        if index == 0x6062:
            return clip_int(demand, 32)
        if index == 0x6064:
            return p
        if index == 0x606C:
            return clip_int(v, 32)
        if index == 0x6077:
            return clip_int(std.torque_per_mille(torque), 16)
        if index == 0x6078:
            return clip_int(std.current_per_mille(i), 16)
        if index == 0x60F4:
            return clip_int(demand - p, 32)
        return self.drive._readers[index](sub)

    def _due(self, pdo: Pdo) -> bool:
        return pdo.valid and pdo.synchronous and self.drive.syncs % pdo.trans_type == 0

    # ---------------------------------------------------------------- free-running drive
    def on_sync(self, ts: float, k: int) -> None:
        """A SYNC arrived at ``ts`` (the ``k``-th since enabling): queue the TPDOs due."""
        drive = self.drive
        pdos = [pdo for pdo in drive.pdos.tpdo if self._due(pdo)]
        if not pdos and not self.delayed:
            return
        sample = self.sample_at(ts)
        lo, hi = drive.options.tpdo_delay_s
        delay = lo if hi <= lo else float(self._rng.uniform(lo, hi))
        at = max(ts + delay, self.queue[-1][0] if self.queue else ts)
        for cob, payload in self.delayed:
            drive.network_send(cob, payload)
        self.delayed = []
        for pdo in pdos:
            self.queue.append((at, ts, k, pdo, self.payload(pdo, sample)))
        drive.timers.set("tpdo", self.queue[0][0], self._send_due)

    def _send_due(self) -> None:
        drive = self.drive
        now = drive.now()
        window = drive.sync_window_us * 1e-6
        while self.queue and self.queue[0][0] <= now + EPS_S:
            _, ts, k, pdo, payload = self.queue.popleft()
            if window and now - ts > window:
                self.stats["window"] += 1
            elif drive.options.tpdo_loss and self._rng.random() < drive.options.tpdo_loss:
                self.stats["overflow"] += 1
            else:
                self._send(k, pdo, payload)
        if self.queue:
            drive.timers.set("tpdo", self.queue[0][0], self._send_due)

    def _send(self, k: int, pdo: Pdo, payload: bytes) -> None:
        fault = self.drive.tpdo_fault(k, pdo.number) if self.drive.tpdo_fault else None
        if fault == "drop":
            self.stats["dropped"] += 1
        elif fault == "delay":
            self.stats["delayed"] += 1
            self.delayed.append((pdo.can_id, payload))
        else:
            self.stats["sent"] += 1
            self.drive.network_send(pdo.can_id, payload)

    # ---------------------------------------------------------------- lockstep drive
    def send_now(self, k: int) -> None:
        """Lockstep: every TPDO due goes out at once, with what the next cycle samples."""
        drive = self.drive
        for cob, payload in self.delayed:
            drive.network_send(cob, payload)
        self.delayed = []
        sample = self._pending()
        for pdo in drive.pdos.tpdo:
            if self._due(pdo):
                self._send(k, pdo, self.payload(pdo, sample))
