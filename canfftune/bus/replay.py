"""Reading a bus log back (:mod:`.buslog`): the SDO transfers between the tool and one node,
reassembled from their frames (CiA 301 §7.2.4), for re-identifying a run offline.

:func:`sdo_transfers` follows the node's SDO channel (requests on 0x600 + id, answers on
0x580 + id) frame by frame, in file order (the log writes a request before its answers):

- an expedited download confirmed by the node (the tool wrote a number, e.g. the recorder's
  channel mask) is a :class:`Transfer` with its data;
- a block upload (initiate, start, sub-blocks of numbered segments each acknowledged by the
  client with the last segment it kept, end with the CRC) is reassembled the way the client did:
  the segments up to each acknowledgement are kept, the rest is dropped (the node sends them
  again), and the CRC-16 the node sent is checked. A transfer that is aborted or restarted is
  dropped; the one that completed counts;
- a block download (the program table) likewise, the roles swapped: the tool's segments up to
  each acknowledgement of the node, the CRC the tool sent checked, complete once the node
  confirmed its end.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
from canopen.sdo.base import SdoBase

from ..errors import TraceError


@dataclass(frozen=True)
class Transfer:
    """One completed SDO transfer: ``kind`` "download" (expedited) or "upload" (block), the
    object, its bytes, when it started [s, the log's time base] and whether its CRC matched
    (uploads; True for downloads)."""

    kind: str
    index: int
    subindex: int
    data: bytes
    t_s: float
    crc_ok: bool = True


@dataclass
class _Upload:
    index: int
    subindex: int
    t_s: float
    size: int | None = None
    phase: str = "init"  # init -> segments -> end
    kept: bytearray = field(default_factory=bytearray)
    block: dict[int, bytes] = field(default_factory=dict)
    last_seq: int | None = None  # the segment with the "no more segments" bit


class _Follower:
    """The state of one node's SDO channel while the frames go by."""

    def __init__(self) -> None:
        self.out: list[Transfer] = []
        self.up: _Upload | None = None
        self.down: _Upload | None = None  # a block download (the same bookkeeping)
        self.pending: tuple[int, int, bytes, float] | None = None  # an expedited download

    def client(self, d: bytes, t: float) -> None:
        b0 = d[0]
        up = self.up
        if self._download_request(d, t):
            return
        self.down = None  # another request: a block download not confirmed is not complete
        if b0 == 0x80:  # abort
            self.up = self.down = self.pending = None
        elif b0 & 0xE3 == 0xA0:  # initiate block upload
            index, sub = struct.unpack_from("<HB", d, 1)
            self.up = _Upload(index, sub, t)
        elif up is not None and b0 == 0xA3 and up.phase == "init":  # start upload
            up.phase = "segments"
        elif up is not None and b0 == 0xA2 and up.phase == "segments":  # sub-block acknowledged
            ackseq = d[1]
            for seq in range(1, ackseq + 1):
                up.kept += up.block.get(seq, b"")
            if up.last_seq is not None and up.last_seq <= ackseq:
                up.phase = "end"
            up.block, up.last_seq = {}, None
        elif b0 & 0xE0 == 0x20 and b0 & 0x02:  # expedited download request
            n = 4 - ((b0 >> 2) & 0x3) if b0 & 0x01 else 4
            index, sub = struct.unpack_from("<HB", d, 1)
            self.pending = (index, sub, d[4 : 4 + n], t)

    def server(self, d: bytes, t: float) -> None:
        b0 = d[0]
        up, down = self.up, self.down
        if down is not None and b0 != 0x80:
            self._download_answer(down, d)
            return
        if up is not None and up.phase == "segments":
            seq = b0 & 0x7F
            up.block[seq] = d[1:8]
            if b0 & 0x80:
                up.last_seq = seq
            return
        if b0 == 0x80:
            self.up = self.down = self.pending = None
        elif up is not None and up.phase == "init" and b0 & 0xE1 == 0xC0:  # initiate response
            up.size = struct.unpack_from("<I", d, 4)[0] if b0 & 0x02 else None
        elif up is not None and up.phase == "end" and b0 & 0xE3 == 0xC1:  # end, with the CRC
            unused = (b0 >> 2) & 0x7
            data = bytes(up.kept[: len(up.kept) - unused])
            crc = struct.unpack_from("<H", d, 1)[0]
            check = SdoBase.crc_cls()  # canopen's CRC-16 (XMODEM), as the client checks it
            check.process(data)
            ok = check.final() == crc
            self.out.append(Transfer("upload", up.index, up.subindex, data, up.t_s, ok))
            self.up = None
        elif b0 == 0x60 and self.pending is not None:  # download confirmed
            index, sub, data, t0 = self.pending
            if struct.unpack_from("<HB", d, 1) == (index, sub):
                self.out.append(Transfer("download", index, sub, data, t0))
            self.pending = None

    def _download_request(self, d: bytes, t: float) -> bool:
        """The tool's frame of a block download (initiate, a segment, the end with its CRC);
        False for any other frame."""
        b0, down = d[0], self.down
        if b0 == 0x80:
            return False
        if down is not None and down.phase == "segments":
            down.block[b0 & 0x7F] = d[1:8]
            if b0 & 0x80:
                down.last_seq = b0 & 0x7F
        elif b0 & 0xE1 == 0xC0:  # initiate block download
            index, sub = struct.unpack_from("<HB", d, 1)
            self.down = _Upload(index, sub, t)
        elif down is not None and down.phase == "end" and b0 & 0xE3 == 0xC1:  # end, with the CRC
            down.kept = down.kept[: len(down.kept) - ((b0 >> 2) & 0x7)]
            down.size = struct.unpack_from("<H", d, 1)[0]  # the CRC, checked at the answer
        else:
            return False
        return True

    def _download_answer(self, down: _Upload, d: bytes) -> None:
        """The node's answer in a block download: initiate, each acknowledgement, the end."""
        b0 = d[0]
        if down.phase == "init" and b0 & 0xE3 == 0xA0:
            down.phase = "segments"
        elif down.phase == "segments" and b0 == 0xA2:  # sub-block acknowledged
            for seq in range(1, d[1] + 1):
                down.kept += down.block.get(seq, b"")
            if down.last_seq is not None and down.last_seq <= d[1]:
                down.phase = "end"
            down.block, down.last_seq = {}, None
        elif down.phase == "end" and b0 == 0xA1:  # end confirmed
            data = bytes(down.kept)
            check = SdoBase.crc_cls()
            check.process(data)
            ok = check.final() == down.size
            self.out.append(Transfer("download", down.index, down.subindex, data, down.t_s, ok))
            self.down = None


def sdo_transfers(frames: Iterable[can.Message], node_id: int) -> list[Transfer]:
    """The completed SDO transfers with node ``node_id`` in ``frames`` (module docstring)."""
    follow = _Follower()
    for msg in frames:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or len(msg.data) < 8:
            continue
        data = bytes(msg.data)
        if msg.arbitration_id == 0x600 + node_id:
            follow.client(data, float(msg.timestamp))
        elif msg.arbitration_id == 0x580 + node_id:
            follow.server(data, float(msg.timestamp))
    return follow.out


def read_log(path: Path) -> Iterator[can.Message]:
    """The frames of a bus log (python-can's readers, by suffix); TraceError if it cannot be
    read."""
    try:
        reader = can.LogReader(str(path))
    except (OSError, ValueError) as err:
        raise TraceError(f"{path}: cannot read the bus log ({err})") from err
    try:
        yield from reader
    except (OSError, ValueError, struct.error) as err:
        raise TraceError(f"{path}: the bus log is damaged ({err})") from err
    finally:
        reader.stop()
