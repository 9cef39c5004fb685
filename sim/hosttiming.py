"""How a PC host behaves on the bus: seeded wake-up lateness, adapter latencies, stalls, loss.

The figures were measured on this project's machines (Linux, Python, a CAN adapter reached
through a user-space transport): a SYNC -> TPDO round trip of 0.65 ms median, 1.7 ms at the
99th percentile and 5-9 ms at worst; about 1 % of the TPDO frames of a 500 Hz cycle arriving after
the next SYNC; a busy-waiting send loop about 1 ms late 5-13 times per 2500 cycles; and
occasional stalls of the whole process of 26-100 ms. :meth:`HostTiming.measured` reproduces
them (``tests/sim/test_hosttiming.py`` checks the model's own statistics, ``sim/README.md``
tabulates them); :meth:`HostTiming.ideal` is a host without any of it.

Each figure is a mixture: a log-normal body (median, shape) plus uniform tails with a stated
probability. Stalls arrive as a Poisson process in simulated time and delay the wake-up that
follows. Everything draws from one seeded :class:`numpy.random.Generator`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Latency:
    """A latency distribution [s]: log-normal body, then uniform tails ``(p, lo, hi)``."""

    median_s: float = 0.0
    sigma: float = 0.0
    tails: tuple[tuple[float, float, float], ...] = ()

    def draw(self, rng: np.random.Generator) -> float:
        u = rng.random()
        acc = 0.0
        for p, lo, hi in self.tails:
            acc += p
            if u < acc:
                return float(rng.uniform(lo, hi))
        if self.median_s <= 0.0:
            return 0.0
        if self.sigma <= 0.0:
            return self.median_s
        return float(self.median_s * math.exp(self.sigma * rng.standard_normal()))


class HostTiming:
    """A seeded host model (module docstring).

    :param seed: Seed of the generator.
    :param wake: Lateness of a timed wake-up [s] (a sleep until a deadline).
    :param send: Adapter latency from ``send()`` to the frame entering the wire [s].
    :param receive: Latency from the end of a frame on the wire to the host seeing it [s].
    :param stall_rate_hz: Mean rate of process stalls [1/s of simulated time].
    :param stall_s: Range of a stall's duration [s].
    :param receive_loss: Probability that a received frame is lost (adapter overflow).
    """

    def __init__(
        self,
        seed: int = 0,
        wake: Latency = Latency(),
        send: Latency = Latency(),
        receive: Latency = Latency(),
        stall_rate_hz: float = 0.0,
        stall_s: tuple[float, float] = (0.026, 0.1),
        receive_loss: float = 0.0,
    ) -> None:
        if not 0.0 <= receive_loss < 1.0:
            raise ValueError(f"receive_loss (={receive_loss}) must be in [0, 1)")
        if stall_rate_hz < 0.0:
            raise ValueError(f"stall_rate_hz (={stall_rate_hz}) must be >= 0")
        self.seed = seed
        self.wake, self.send, self.receive = wake, send, receive
        self.stall_rate_hz, self.stall_s = stall_rate_hz, stall_s
        self.receive_loss = receive_loss
        self._rng = np.random.default_rng(seed)
        self._last_wake_t: float | None = None
        #: stalls drawn so far (count, total duration [s])
        self.stalls = 0
        self.stalled_s = 0.0

    @classmethod
    def ideal(cls) -> HostTiming:
        """A host that is never late and an adapter without latency."""
        return cls()

    @classmethod
    def measured(
        cls, seed: int = 0, receive_loss: float = 0.0, stall_rate_hz: float = 1.0 / 30.0
    ) -> HostTiming:
        """The host measured here (module docstring)."""
        return cls(
            seed,
            wake=Latency(30e-6, 0.5, ((0.003, 0.8e-3, 1.3e-3),)),
            send=Latency(0.1e-3, 0.35),
            receive=Latency(0.25e-3, 0.45, ((0.012, 1.0e-3, 4.0e-3), (0.001, 5e-3, 9e-3))),
            stall_rate_hz=stall_rate_hz,
            receive_loss=receive_loss,
        )

    def wake_lateness_s(self, now_s: float | None = None) -> float:
        """How late the next timed wake-up is [s]; ``now_s`` (simulated time) spaces stalls."""
        late = self.wake.draw(self._rng)
        if self.stall_rate_hz > 0.0 and now_s is not None:
            dt = 0.0 if self._last_wake_t is None else max(now_s - self._last_wake_t, 0.0)
            self._last_wake_t = now_s
            if self._rng.random() < -math.expm1(-self.stall_rate_hz * dt):
                stall = float(self._rng.uniform(*self.stall_s))
                self.stalls += 1
                self.stalled_s += stall
                late += stall
        return late

    def send_latency_s(self) -> float:
        """Adapter latency of one sent frame [s]."""
        return self.send.draw(self._rng)

    def receive_latency_s(self) -> float:
        """Latency of one received frame [s]."""
        return self.receive.draw(self._rng)

    def drop_received(self) -> bool:
        """Whether the adapter loses this received frame."""
        return self.receive_loss > 0.0 and bool(self._rng.random() < self.receive_loss)
