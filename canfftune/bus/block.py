"""SDO block transfers (CiA 301 §7.2.4.3) that recover lost frames where the protocol lets them:
the exchange :mod:`.sdo`'s policy runs, where canopen's block client cannot recover a lost
acknowledgement or end frame.

Upload (the drive sends): a segment missing or out of order is asked for again by the
acknowledgement of its sub-block (its ``ackseq``); when nothing more arrives for ``timeout_s``
the last acknowledgement is sent again (it, or the sub-block's last segment, was lost). The
block size the tool asks for shrinks with the losses it sees (a lost segment costs the rest of
its sub-block): about sqrt(2 / loss rate) segments, 127 on a clean bus.

Download (the tool sends): the drive acknowledges each sub-block with the last segment it took in
order, and the rest is sent again as the next sub-block; when no acknowledgement comes, the
sub-block's last segment is sent again (it may have been the one lost), which makes the drive
acknowledge; a lost end frame is sent again.

What the protocol cannot recover ends in an abort, a CRC or a length mismatch: an
:class:`~canopen.sdo.exceptions.SdoCommunicationError` or a transport abort, for the policy to
restart the transfer whole. That is a lost end frame of an upload (about one frame per
transfer) and a lost acknowledgement of a download sub-block (the drive has moved on to the
next sub-block and cannot say how much of the last one it took): one frame per sub-block.
Every wait is on the SDO client's response queue, which waits on the run's clock.
"""

from __future__ import annotations

import math
import queue
import struct
from collections.abc import Callable
from dataclasses import dataclass

import canopen
from canopen.sdo.constants import RESPONSE_ABORTED
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

#: ``(done, total)`` [bytes]
Progress = Callable[[int, int], None]
SEGMENT = 7
MAX_BLKSIZE = 127
MIN_BLKSIZE = 4
#: consecutive waits without progress before a transfer is given up
STALLS = 4
#: a sub-block segment's byte 0: the last segment flag and the sequence number 1..127
LAST = 0x80
#: aborts a drive answers a late frame of an earlier transfer with (unknown command, invalid
#: sequence number): before the initiate's answer they are not about this one
STALE_ABORTS = (0x05040001, 0x05040003)
#: the drive's answer when the data it took is not the size announced (after a lost
#: acknowledgement taken for a whole sub-block): the transfer is to be restarted
ABORT_LENGTH = 0x06070010


@dataclass
class _Losses:
    """Segments sent and lost so far (the drive's, seen by their sequence numbers)."""

    sent: int = 0
    lost: int = 0

    def blksize(self) -> int:
        """The block size that loses least to retransmission at the loss rate seen."""
        if self.lost == 0:
            return MAX_BLKSIZE
        rate = max(self.lost / max(self.sent, 1), 1e-4)
        return int(min(max(round(math.sqrt(2.0 / rate)), MIN_BLKSIZE), MAX_BLKSIZE))


class _Upload:
    """The state of one block upload: the data taken, the sub-block being received (segments
    in order), the acknowledgement to send (again), the block size asked for."""

    def __init__(self, client: BlockClient, size: int | None, progress: Progress | None) -> None:
        self.client, self.size, self.progress = client, size, progress
        self.out = bytearray()
        self.block: list[bytes] = []
        self.ack = bytes([0xA3])  # start the upload; then the last acknowledgement
        self.blksize = MAX_BLKSIZE
        self.losses = _Losses()
        self.done = False
        self.seen = False  # a segment of the present sub-block came (in order or not)

    def segment(self, frame: bytes) -> None:
        """One frame of a sub-block: taken if it is the next in order; the sub-block's last
        (its block size reached, or the last segment of the data) is acknowledged."""
        b0 = frame[0]
        seq = b0 & 0x7F
        if not 1 <= seq <= MAX_BLKSIZE:
            return  # not a segment (an earlier answer)
        self.seen = True
        if not self.block and seq != 1:
            # a late segment of the sub-block before (already acknowledged), or this one's
            # first was lost: never acknowledged on its own (an answer to a late frame puts
            # the drive a sub-block ahead of us, and each such answer makes another); a lost
            # first segment is acknowledged when the sub-block's time is up
            return
        if seq == len(self.block) + 1:
            self.block.append(frame[1:8])
        if seq >= self.blksize or b0 & LAST:
            self.acknowledge(seq, last=bool(b0 & LAST) and len(self.block) == seq)

    def acknowledge(self, sent: int, last: bool) -> None:
        """Acknowledge the segments taken in order of a sub-block of ``sent`` segments."""
        taken = len(self.block)
        self.losses.sent += max(sent, taken)
        # one lost segment costs the rest of the sub-block, but only it was lost: the rate is
        # of lost segments (counting the rest made one loss in 600 look like 17 % and shrank
        # the block to 4 segments for the rest of the transfer)
        self.losses.lost += 1 if sent > taken else 0
        self.out += b"".join(self.block)
        self.block, self.seen = [], False
        self.blksize = self.losses.blksize()
        self.ack = bytes([0xA2, taken, self.blksize])
        self.client._send(self.ack)
        self.done = last
        if self.progress is not None:
            self.progress(len(self.out), max(self.size or 0, len(self.out)))


class BlockClient:
    """Block upload and download through canopen's SDO client ``sdo`` (its response queue and
    its request COB-ID), waiting ``timeout_s`` [s] for each answer."""

    def __init__(self, sdo: canopen.sdo.SdoClient, timeout_s: float) -> None:
        self.sdo = sdo
        self.timeout_s = timeout_s

    # --- frames -------------------------------------------------------------------------------
    def _send(self, frame: bytes) -> None:
        self.sdo.send_request(frame.ljust(8, b"\0"))

    def _next(self) -> bytes | None:
        """The next answer (None after ``timeout_s``); an abort raises SdoAbortedError."""
        try:
            frame = bytes(self.sdo.responses.get(timeout=self.timeout_s))
        except queue.Empty:
            return None
        if len(frame) >= 8 and frame[0] == RESPONSE_ABORTED:
            raise SdoAbortedError(struct.unpack_from("<L", frame, 4)[0])
        return frame

    def _drain(self) -> None:
        try:
            while True:
                self.sdo.responses.get_nowait()
        except queue.Empty:
            pass

    def _initiate(self, request: bytes, answer_cs: int, index: int, subindex: int) -> bytes:
        """Send an initiate request until its answer (command specifier ``answer_cs``, the
        same object) comes."""
        self._drain()
        for attempt in range(STALLS):
            if attempt:  # a drive still in a sub-block takes every frame for a segment
                self._send(struct.pack("<BHBL", 0x80, index, subindex, 0x05040000))
            self._send(request)
            try:
                while (frame := self._next()) is not None:
                    if frame[0] & 0xE0 == answer_cs and struct.unpack_from("<HB", frame, 1) == (
                        index,
                        subindex,
                    ):
                        return frame
            except SdoAbortedError as err:
                # the drive's answer to a frame of the transfer before (still on its way)
                if int(err.code) not in STALE_ABORTS or attempt + 1 == STALLS:
                    raise
        raise SdoCommunicationError("no answer to the block transfer's initiate request")

    def _crc(self, data: bytes) -> int:
        crc = self.sdo.crc_cls()
        crc.process(data)
        return int(crc.final())

    # --- upload -------------------------------------------------------------------------------
    def upload(self, index: int, subindex: int, progress: Progress | None = None) -> bytes:
        """Read a DOMAIN by block upload (CRC checked here)."""
        head = struct.pack("<BHBBB", 0xA4, index, subindex, MAX_BLKSIZE, 0)
        answer = self._initiate(head, 0xC0, index, subindex)
        size = struct.unpack_from("<L", answer, 4)[0] if answer[0] & 0x02 else None
        up = _Upload(self, size, progress)
        self._send(up.ack)
        stalls = 0
        while not up.done:
            frame = self._next()
            if frame is None:  # our acknowledgement, or the sub-block's last segments, lost
                stalls += 1
                if stalls > STALLS:
                    raise SdoCommunicationError("block upload: no more segments")
                if up.seen:  # the sub-block came in part: what came in order
                    up.acknowledge(up.blksize, last=False)
                else:  # nothing came: our acknowledgement (or the start) was lost
                    self._send(up.ack)
                continue
            stalls = 0
            up.segment(frame)
        return self._upload_end(up.out, size, bool(answer[0] & 0x04), up.ack)

    def _upload_end(self, out: bytearray, size: int | None, crc_on: bool, ack: bytes) -> bytes:
        """The end frame: unused bytes of the last segment, the CRC; then the end response."""
        for _ in range(STALLS):
            frame = self._next()
            if frame is None:
                self._send(ack)  # the drive's end frame, or our acknowledgement, was lost
                continue
            if frame[0] & 0xE3 != 0xC1:
                continue
            data = bytes(out[: len(out) - ((frame[0] >> 2) & 0x7)])
            if crc_on and struct.unpack_from("<H", frame, 1)[0] != self._crc(data):
                raise SdoCommunicationError("block upload: CRC mismatch")
            if size is not None and len(data) != size:
                raise SdoCommunicationError(f"block upload: {len(data)} of {size} bytes")
            self._send(bytes([0xA1]))
            return data
        raise SdoCommunicationError("block upload: no end frame")

    # --- download -----------------------------------------------------------------------------
    def download(
        self, index: int, subindex: int, data: bytes, progress: Progress | None = None
    ) -> None:
        """Write a DOMAIN by block download (CRC checked by the drive)."""
        head = struct.pack("<BHBL", 0xC6, index, subindex, len(data))
        answer = self._initiate(head, 0xA0, index, subindex)
        blksize = answer[4] or MAX_BLKSIZE
        pos = 0
        while True:
            taken, blksize = self._sub_block(data, pos, blksize)
            pos += taken * SEGMENT
            if progress is not None:
                progress(min(pos, len(data)), len(data))
            if pos >= len(data):
                break
        unused = (SEGMENT - len(data) % SEGMENT) % SEGMENT if data else 0
        end = struct.pack("<BH", 0xC1 | (unused << 2), self._crc(data))
        for attempt in range(STALLS):
            self._send(end)
            try:
                while (frame := self._next()) is not None:
                    if frame[0] == 0xA1:
                        return
            except SdoAbortedError as err:
                if int(err.code) == ABORT_LENGTH:  # it took other segments than we think
                    raise SdoCommunicationError("block download: length mismatch") from err
                if attempt == 0:
                    raise
                # the end response was lost: the drive may have written the data or not
                raise SdoCommunicationError("block download: end response lost") from err
        raise SdoCommunicationError("block download: no end response")

    def _sub_block(self, data: bytes, pos: int, blksize: int) -> tuple[int, int]:
        """Send the sub-block from byte ``pos``; the segments the drive took in order and the
        block size it asks for next."""
        segments = []
        for seq in range(1, blksize + 1):
            chunk = data[pos + (seq - 1) * SEGMENT : pos + seq * SEGMENT]
            last = pos + seq * SEGMENT >= len(data)
            segments.append(bytes([seq | (LAST if last else 0)]) + chunk)
            if last:
                break
        for segment in segments:
            self._send(segment)
        for attempt in range(STALLS):
            try:
                while (frame := self._next()) is not None:
                    if frame[0] & 0xE3 == 0xA2 and frame[1] <= len(segments):
                        if attempt and frame[1] == 0:
                            # the drive has moved on (its acknowledgement was lost) or took
                            # none of the sub-block: which, nobody can tell
                            raise SdoCommunicationError("block download: acknowledgement lost")
                        return frame[1], frame[2] or blksize
            except SdoAbortedError as err:
                if not attempt:
                    raise
                # a drive that had left the sub-block took the repeated segment for a request
                raise SdoCommunicationError(f"block download: out of step ({err})") from err
            self._send(segments[-1])  # makes a drive that waits for it acknowledge
        raise SdoCommunicationError("block download: no acknowledgement")
