"""Bus budget of a cyclic (CSP) stream: the bits one cycle puts on the wire, before motion.

Classical CAN, worst case: a data frame with n bytes and an 11-bit identifier occupies
47 + 8n bits (start of frame through the 3-bit intermission) plus at most
floor((34 + 8n - 1) / 4) stuff bits; with a 29-bit identifier 67 + 8n plus
floor((54 + 8n - 1) / 4). A cycle is the SYNC, the RPDOs the tool sends and the TPDOs the drive
answers with. The planned load (worst case) must stay below a limit (default 70 %), so SDO
traffic and emergency messages still get through, and the frames must fit in the cycle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

#: the planned bus load a stream may use at most (the rest is for SDO, EMCY, heartbeat)
MAX_LOAD = 0.7


def frame_bits_worst(n_bytes: int, extended: bool = False) -> int:
    """Worst-case bits of one classical CAN data frame with ``n_bytes`` (0..8) of data."""
    if not 0 <= n_bytes <= 8:
        raise ValueError(f"a classical CAN frame carries 0..8 bytes, not {n_bytes}")
    base = (67 if extended else 47) + 8 * n_bytes
    stuffed = (54 if extended else 34) + 8 * n_bytes
    return base + (stuffed - 1) // 4


@dataclass(frozen=True)
class Budget:
    """One cycle's worst-case bits [bit], the load at the cycle rate [0..1] and the highest
    cycle rate [Hz] whose load stays within ``max_load``."""

    bits_per_cycle: int
    cycle_hz: float
    bitrate_bit_s: int
    max_load: float

    @property
    def load(self) -> float:
        """Worst-case share of the bus' bit time the stream takes [0..1]."""
        return self.bits_per_cycle * self.cycle_hz / self.bitrate_bit_s

    @property
    def cycle_time_s(self) -> float:
        """Wire time of one cycle's frames [s]."""
        return self.bits_per_cycle / self.bitrate_bit_s

    @property
    def max_cycle_hz(self) -> float:
        """The highest cycle rate [Hz] whose load stays within ``max_load``."""
        return self.max_load * self.bitrate_bit_s / self.bits_per_cycle

    @property
    def fits(self) -> bool:
        """Whether the load stays within ``max_load``."""
        return self.load <= self.max_load

    def max_cycle_hz_dividing(self, loop_hz: float) -> float | None:
        """The highest cycle rate [Hz] within the load limit that divides ``loop_hz`` [Hz]
        (the drive's loop interpolates a whole number of its cycles per SYNC), or None."""
        return highest_rate_dividing(loop_hz, self.max_cycle_hz)

    def as_dict(self) -> dict[str, float | int | bool]:
        """The budget, for JSON."""
        return {
            "bits_per_cycle": self.bits_per_cycle,
            "cycle_hz": self.cycle_hz,
            "bitrate_bit_s": self.bitrate_bit_s,
            "load": self.load,
            "max_load": self.max_load,
            "max_cycle_hz": self.max_cycle_hz,
            "fits": self.fits,
        }


def cycle_budget(
    frame_bytes: Sequence[int], cycle_hz: float, bitrate_bit_s: int, max_load: float = MAX_LOAD
) -> Budget:
    """The budget of a cycle made of frames with these data lengths [bytes] (SYNC included)."""
    if not cycle_hz > 0 or not bitrate_bit_s > 0:
        raise ValueError(f"cycle_hz (={cycle_hz}) and bitrate_bit_s (={bitrate_bit_s}) must be > 0")
    return Budget(
        sum(frame_bits_worst(n) for n in frame_bytes), float(cycle_hz), int(bitrate_bit_s), max_load
    )


def highest_rate_dividing(loop_hz: float, limit_hz: float) -> float | None:
    """The highest rate <= ``limit_hz`` [Hz] that is ``loop_hz`` divided by a whole number
    (a capture rate that divides the drive's loop rate), or None."""
    if limit_hz <= 0:
        return None
    n = max(math.ceil(loop_hz / limit_hz - 1e-9), 1)
    return loop_hz / n
