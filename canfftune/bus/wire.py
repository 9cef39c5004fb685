"""How long classical CAN frames occupy the wire: the exact bit count of each frame, stuff bits
included, computed for many frames at once (the tool's bus meter, :mod:`.meter`).

A data or remote frame with an 11-bit identifier is 47 + 8n bits from the start-of-frame bit
through the 3-bit intermission (n data bytes; 67 + 8n with a 29-bit identifier), plus the stuff
bits its transmitter inserts: after five equal bits a complementary bit, which counts towards
the next run, from the start-of-frame bit through the end of the CRC-15. The CRC (polynomial
0x4599, register starting at 0) covers the same bits before it. CAN FD frames are not counted
here (the tool does not send them).

The frames of a batch are grouped by format and data length; each group is one bit matrix, its
CRC one product with the generator matrix of that length (the CRC is linear over GF(2)), and the
stuffing a walk over the bit columns that advances every frame of the group at once.
"""

from __future__ import annotations

import functools
from collections import defaultdict
from collections.abc import Iterable, Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

#: CRC-15 generator polynomial of classical CAN (x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1)
CRC15_POLY = 0x4599
#: bits after the CRC: CRC delimiter, ACK slot, ACK delimiter, 7 end-of-frame, 3 intermission
TAIL_BITS = 13
#: a transmitter inserts a stuff bit after this many equal bits
STUFF_RUN = 5

BitMatrix = NDArray[np.uint8]


class Frame(NamedTuple):
    """One classical CAN frame as the wire sees it: identifier, 29-bit format, remote, the DLC
    and the data bytes (none for a remote frame)."""

    arbitration_id: int
    extended: bool
    remote: bool
    dlc: int
    data: bytes


def _field(values: NDArray[np.int64], width: int) -> BitMatrix:
    """Each value as ``width`` bits, most significant first: shape (frames, width)."""
    shifts = np.arange(width - 1, -1, -1, dtype=np.int64)
    return ((values[:, None] >> shifts) & 1).astype(np.uint8)


def _head(frames: Sequence[Frame], extended: bool) -> BitMatrix:
    """SOF, arbitration and control fields (through the DLC) of frames of one format."""
    ids = np.array([f.arbitration_id for f in frames], dtype=np.int64)
    rtr = np.array([[1 if f.remote else 0] for f in frames], dtype=np.uint8)
    dlc = _field(np.array([f.dlc for f in frames], dtype=np.int64), 4)
    n = len(frames)
    sof = np.zeros((n, 1), dtype=np.uint8)
    if extended:
        ids &= 0x1FFFFFFF
        ones = np.ones((n, 2), dtype=np.uint8)  # SRR, IDE
        r1r0 = np.zeros((n, 2), dtype=np.uint8)
        parts = [sof, _field(ids >> 18, 11), ones, _field(ids & 0x3FFFF, 18), rtr, r1r0, dlc]
    else:
        ide_r0 = np.zeros((n, 2), dtype=np.uint8)
        parts = [sof, _field(ids & 0x7FF, 11), rtr, ide_r0, dlc]
    return np.hstack(parts)


@functools.lru_cache(maxsize=64)
def _crc_generator(length: int) -> NDArray[np.int64]:
    """The CRC-15 of each unit vector of ``length`` bits: row i is the CRC of the message whose
    only set bit is bit i (so the CRC of any message is the XOR of the rows of its set bits)."""
    rows = np.zeros((length, 15), dtype=np.int64)
    crc = CRC15_POLY  # the register after a single 1 bit fed into a zero register
    for i in range(length - 1, -1, -1):  # bit i is followed by length-1-i zero bits
        rows[i] = [(crc >> (14 - k)) & 1 for k in range(15)]
        top = (crc >> 14) & 1
        crc = (crc << 1) & 0x7FFF
        if top:
            crc ^= CRC15_POLY
    return rows


def _stuff_bits(bits: BitMatrix) -> NDArray[np.int64]:
    """Stuff bits of each row (all rows advanced together, column by column)."""
    n = bits.shape[0]
    count = np.zeros(n, dtype=np.int64)
    run = np.zeros(n, dtype=np.int64)
    last = np.full(n, 2, dtype=np.uint8)  # no bit yet
    for col in bits.T:
        run = np.where(col == last, run + 1, 1)
        hit = run == STUFF_RUN
        count += hit
        last = np.where(hit, 1 - col, col).astype(np.uint8)
        run = np.where(hit, 1, run)
    return count


def _group_bits(frames: Sequence[Frame], extended: bool, n_data: int) -> NDArray[np.int64]:
    """Wire bits of frames of one format with ``n_data`` data bytes each."""
    head = _head(frames, extended)
    if n_data:
        raw = np.frombuffer(b"".join(f.data for f in frames), dtype=np.uint8)
        payload = np.unpackbits(raw.reshape(len(frames), n_data), axis=1)
        body = np.hstack([head, payload])
    else:
        body = head
    crc = (body.astype(np.int64) @ _crc_generator(body.shape[1])) & 1
    stuffed = np.hstack([body, crc.astype(np.uint8)])
    return stuffed.shape[1] + _stuff_bits(stuffed) + TAIL_BITS


def frames_bits(frames: Iterable[Frame]) -> NDArray[np.int64]:
    """The wire bits of each frame, in order (module docstring)."""
    items = list(frames)
    out = np.zeros(len(items), dtype=np.int64)
    groups: defaultdict[tuple[bool, int], list[int]] = defaultdict(list)
    for k, f in enumerate(items):
        if not 0 <= f.dlc <= 8 or len(f.data) > 8:
            raise ValueError(f"not a classical CAN frame: dlc {f.dlc}, {len(f.data)} data bytes")
        groups[(f.extended, 0 if f.remote else len(f.data))].append(k)
    for (extended, n_data), idx in groups.items():
        out[idx] = _group_bits([items[k] for k in idx], extended, n_data)
    return out


def frame_bits(frame: Frame) -> int:
    """The wire bits of one frame (see :func:`frames_bits`)."""
    return int(frames_bits([frame])[0])
