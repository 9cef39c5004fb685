"""An SDO server with block transfer, early write checks and range checks.

canopen's stock :class:`canopen.sdo.SdoServer` answers block requests with a plain upload or an
abort, checks writability only at the end of a segmented download and never checks an object's
``LowLimit``/``HighLimit``. :class:`BlockSdoServer` adds (CiA 301 §7.2.4.3):

- block download and block upload with CRC (CRC-16-CCITT XMODEM, canopen's own
  :attr:`canopen.sdo.base.SdoBase.crc_cls`), block sizes 1..127 negotiated per block, sequence
  numbers, acknowledgement with ``ackseq`` and retransmission from the first segment that was
  missing or out of order, CRC mismatch -> abort 0x05040004;
- the protocol switch threshold (``pst``) of a block upload request;
- a write to a missing (0x06020000, 0x06090011) or read-only (0x06010002) object rejected at the
  initiate request, before any data segment is sent (expedited, segmented and block);
- range checks against the object dictionary: 0x06090031 value too high, 0x06090032 too low,
  0x06090030 for a NaN, 0x06070010 for a wrong length of a number;
- :attr:`BlockSdoServer.download_checks`: callables ``(index, subindex, size)`` run at the
  initiate request of every write, where ``size`` is the announced size in bytes or ``None``; they
  raise :class:`canopen.SdoAbortedError` to refuse (e.g. a table too long: 0x05040005).

No protocol timeouts: a transfer abandoned by the client is dropped at its next initiate request.
"""

from __future__ import annotations

import logging
import math
import struct
from collections.abc import Callable

import canopen
from canopen import objectdictionary
from canopen.sdo import SdoAbortedError, SdoServer
from canopen.sdo.constants import (
    ABORT_CRC_ERROR,
    ABORT_GENERAL_ERROR,
    ABORT_INVALID_BLOCK_SIZE,
    ABORT_INVALID_COMMAND_SPECIFIER,
    ABORT_INVALID_SEQUENCE_NUMBER,
    ABORT_INVALID_VALUE,
    ABORT_LENGTH_NOT_MATCHED,
    ABORT_NO_DATA_AVAILABLE,
    ABORT_NOT_IN_OD,
    ABORT_VALUE_TOO_HIGH,
    ABORT_VALUE_TOO_LOW,
    ABORT_WRITE_READONLY,
    BLOCK_SIZE_SPECIFIED,
    BLOCK_TRANSFER_RESPONSE,
    CRC_SUPPORTED,
    END_BLOCK_TRANSFER,
    EXPEDITED,
    INITIATE_BLOCK_TRANSFER,
    NO_MORE_BLOCKS,
    REQUEST_ABORTED,
    REQUEST_BLOCK_DOWNLOAD,
    REQUEST_BLOCK_UPLOAD,
    REQUEST_DOWNLOAD,
    REQUEST_SEGMENT_DOWNLOAD,
    REQUEST_SEGMENT_UPLOAD,
    REQUEST_UPLOAD,
    RESPONSE_ABORTED,
    RESPONSE_BLOCK_DOWNLOAD,
    RESPONSE_BLOCK_UPLOAD,
    SDO_STRUCT,
    SIZE_SPECIFIED,
    START_BLOCK_UPLOAD,
)

logger = logging.getLogger(__name__)

#: ``(index, subindex, size or None)``; raises :class:`canopen.SdoAbortedError` to refuse a write.
DownloadCheck = Callable[[int, int, "int | None"], None]

# Transfer states
_IDLE = "idle"
_SEG_UPLOAD = "segmented upload"
_SEG_DOWNLOAD = "segmented download"
_BLK_DOWNLOAD = "block download, sub-block"
_BLK_DOWNLOAD_END = "block download, end"
_BLK_UPLOAD_START = "block upload, waiting for start"
_BLK_UPLOAD_ACK = "block upload, waiting for ack"
_BLK_UPLOAD_END = "block upload, waiting for end"

_SEGMENT_BYTES = 7
_MAX_BLKSIZE = 127


def find_variable(
    od: objectdictionary.ObjectDictionary, index: int, subindex: int
) -> objectdictionary.ODVariable:
    """The variable at ``index:subindex``, or abort 0x06020000 / 0x06090011 (CiA 301)."""
    if index not in od:
        raise SdoAbortedError(ABORT_NOT_IN_OD)
    obj = od[index]
    if isinstance(obj, objectdictionary.ODVariable):
        if subindex != 0:
            # A VAR has sub-index 0 only
            raise SdoAbortedError(0x06090011)
        return obj
    if subindex not in obj:
        raise SdoAbortedError(0x06090011)
    return obj[subindex]


def check_value(var: objectdictionary.ODVariable, data: bytes) -> None:
    """Abort unless ``data`` is a valid encoding of a value inside the variable's range.

    Numbers must have the exact length of their type (0x06070010); a NaN is refused (0x06090030);
    a value above ``var.max`` aborts 0x06090031, below ``var.min`` 0x06090032.
    """
    if var.data_type not in objectdictionary.NUMBER_TYPES:
        return
    if 8 * len(data) != len(var):
        raise SdoAbortedError(ABORT_LENGTH_NOT_MATCHED)
    value = var.decode_raw(data)
    if not isinstance(value, int | float) or math.isnan(value):
        raise SdoAbortedError(ABORT_INVALID_VALUE)
    if var.max is not None and value > var.max:
        raise SdoAbortedError(ABORT_VALUE_TOO_HIGH)
    if var.min is not None and value < var.min:
        raise SdoAbortedError(ABORT_VALUE_TOO_LOW)


class BlockSdoServer(SdoServer):
    """SDO server of a :class:`canopen.LocalNode` with block transfer and early checks.

    Use :func:`install` to put it in place of the node's stock server.

    :param rx_cobid: COB-ID the server receives on (0x600 + node id).
    :param tx_cobid: COB-ID the server answers on (0x580 + node id).
    :param node: The local node owning the object dictionary and its data.
    """

    #: Block size the server asks for in a block download (1..127 segments)
    blksize = _MAX_BLKSIZE

    def __init__(self, rx_cobid: int, tx_cobid: int, node: canopen.LocalNode) -> None:
        super().__init__(rx_cobid, tx_cobid, node)
        self._index = 0
        self._subindex = 0
        self._state = _IDLE
        #: Checks run at the initiate request of every write, see the module docstring
        self.download_checks: list[DownloadCheck] = []
        # block download
        self._size: int | None = None
        self._client_crc = False
        self._ackseq = 0
        self._last_received = False
        # block upload
        self._data = b""
        self._pos = 0
        self._block_start = 0
        self._block_segments = 0
        self._up_blksize = _MAX_BLKSIZE
        # busy (writing flash): requests wait, answers are held until release()
        self._holding = False
        self._held_requests: list[bytes] = []
        self._held_answers: list[bytes] = []

    # ---------------------------------------------------------------- busy
    def hold(self) -> None:
        """The drive is busy (writing its flash): from now on answers are held and requests
        wait, in order, until :meth:`release`."""
        self._holding = True

    def release(self) -> None:
        """Busy no more: send the held answers, then serve the requests that waited."""
        self._holding = False
        answers, self._held_answers = self._held_answers, []
        for answer in answers:
            super().send_response(answer)
        while self._held_requests and not self._holding:
            self.on_request(self.rx_cobid, bytearray(self._held_requests.pop(0)), 0.0)

    def forget_held(self) -> None:
        """The drive restarted: what was held is gone."""
        self._holding = False
        self._held_answers, self._held_requests = [], []

    def send_response(self, response: bytes | bytearray) -> None:
        """Send an answer (held while the drive is busy)."""
        if self._holding:
            self._held_answers.append(bytes(response))
        else:
            super().send_response(response)

    # ---------------------------------------------------------------- dispatch
    def on_request(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """Handle one frame received on the server's COB-ID (runs in the notifier thread)."""
        if self._holding:
            self._held_requests.append(bytes(data))
            return
        frame = bytes(data).ljust(8, b"\x00")
        command = frame[0]
        try:
            if self._state == _BLK_DOWNLOAD:
                # In a sub-block every frame is a segment: byte 0 is c | seqno, seqno 1..127.
                # An abort from the client (0x80, seqno 0) is the only exception.
                if command == REQUEST_ABORTED:
                    self.request_aborted(frame)
                else:
                    self._block_download_segment(frame)
                return
            ccs = command & 0xE0
            if ccs == REQUEST_ABORTED:
                self.request_aborted(frame)
            elif ccs in (REQUEST_UPLOAD, REQUEST_DOWNLOAD):
                self._begin(frame)
                if ccs == REQUEST_UPLOAD:
                    self.init_upload(frame)
                else:
                    self.init_download(frame)
            elif ccs == REQUEST_SEGMENT_UPLOAD and self._state == _SEG_UPLOAD:
                self.segmented_upload(command)
            elif ccs == REQUEST_SEGMENT_DOWNLOAD and self._state == _SEG_DOWNLOAD:
                self.segmented_download(command, frame)
            elif ccs == REQUEST_BLOCK_UPLOAD:
                self.block_upload(frame)
            elif ccs == REQUEST_BLOCK_DOWNLOAD:
                self.block_download(frame)
            else:
                raise SdoAbortedError(ABORT_INVALID_COMMAND_SPECIFIER)
        except SdoAbortedError as exc:
            self._state = _IDLE
            self.abort(exc.code)
        except Exception as exc:  # a bug in a callback must not kill the notifier thread
            logger.exception("SDO request 0x%02X failed: %s", command, exc)
            self._state = _IDLE
            self.abort(ABORT_GENERAL_ERROR)

    def _begin(self, data: bytes) -> None:
        """Start a new transfer (dropping any unfinished one) for the index in ``data``."""
        _, self._index, self._subindex = SDO_STRUCT.unpack_from(data)
        self._state = _IDLE
        self._data = b""
        self._buffer = bytearray()

    def request_aborted(self, data: bytes) -> None:
        """The client aborted: drop the transfer."""
        self._state = _IDLE
        self._data = b""
        (code,) = struct.unpack_from("<L", data, 4)
        self.last_received_error = code
        logger.info("Client aborted 0x%04X:%02X with 0x%08X", self._index, self._subindex, code)

    # ---------------------------------------------------------------- checks
    def _check_download(self, index: int, subindex: int, size: int | None) -> None:
        """Checks of a write at its initiate request: exists, writable, size accepted."""
        var = find_variable(self.od, index, subindex)
        if not var.writable:
            raise SdoAbortedError(ABORT_WRITE_READONLY)
        if (
            size is not None
            and var.data_type in objectdictionary.NUMBER_TYPES
            and 8 * size != len(var)
        ):
            raise SdoAbortedError(ABORT_LENGTH_NOT_MATCHED)
        for check in self.download_checks:
            check(index, subindex, size)

    def _write(self, index: int, subindex: int, data: bytes) -> None:
        """Range-check ``data`` and hand it to the node (its write callbacks may abort)."""
        var = find_variable(self.od, index, subindex)
        check_value(var, data)
        self._node.set_data(index, subindex, data, check_writable=True)

    # ---------------------------------------------------------------- expedited / segmented
    def init_upload(self, request: bytes) -> None:
        """Initiate an expedited or segmented upload."""
        _, index, subindex = SDO_STRUCT.unpack_from(request)
        find_variable(self.od, index, subindex)
        super().init_upload(request)
        self._state = _SEG_UPLOAD if self._buffer else _IDLE

    def segmented_upload(self, command: int) -> None:
        """Send the next segment of a segmented upload."""
        super().segmented_upload(command)
        if not self._buffer:
            self._state = _IDLE

    def init_download(self, request: bytes) -> None:
        """Initiate an expedited or segmented download, refusing a bad target right away."""
        command, index, subindex = SDO_STRUCT.unpack_from(request)
        response = bytearray(8)
        SDO_STRUCT.pack_into(response, 0, 0x60, index, subindex)  # initiate download response
        if command & EXPEDITED:
            size = 4 - ((command >> 2) & 0x3) if command & SIZE_SPECIFIED else 4
            self._check_download(index, subindex, size if command & SIZE_SPECIFIED else None)
            data = request[4 : 4 + size]
            var = find_variable(self.od, index, subindex)
            if not command & SIZE_SPECIFIED and var.data_type in objectdictionary.NUMBER_TYPES:
                data = data[: len(var) // 8]
            self._write(index, subindex, data)
            self._state = _IDLE
        else:
            size = struct.unpack_from("<L", request, 4)[0] if command & SIZE_SPECIFIED else None
            self._check_download(index, subindex, size)
            self._size = size
            self._buffer = bytearray()
            self._toggle = 0
            self._state = _SEG_DOWNLOAD
        self.send_response(response)

    def segmented_download(self, command: int, request: bytes) -> None:
        """Receive one segment of a segmented download; write the data after the last one."""
        if command & 0x10 != self._toggle:
            raise SdoAbortedError(0x05030000)  # toggle bit not alternated
        last_byte = 8 - ((command >> 1) & 0x7)
        self._buffer.extend(request[1:last_byte])
        if command & 0x01:  # no more segments
            if self._size is not None and len(self._buffer) != self._size:
                raise SdoAbortedError(ABORT_LENGTH_NOT_MATCHED)
            self._write(self._index, self._subindex, bytes(self._buffer))
            self._buffer = bytearray()
            self._state = _IDLE
        response = bytearray(8)
        response[0] = 0x20 | self._toggle  # download segment response
        self._toggle ^= 0x10
        self.send_response(response)

    # ---------------------------------------------------------------- block download
    def block_download(self, data: bytes) -> None:
        """Initiate (cs 0) or end (cs 1) a block download."""
        command = data[0]
        subcommand = command & 0x1
        if subcommand == INITIATE_BLOCK_TRANSFER and not command & 0x18:
            self._begin(data)
            self._client_crc = bool(command & CRC_SUPPORTED)
            self._size = (
                struct.unpack_from("<L", data, 4)[0] if command & BLOCK_SIZE_SPECIFIED else None
            )
            self._check_download(self._index, self._subindex, self._size)
            self._buffer = bytearray()
            self._ackseq = 0
            self._last_received = False
            self._state = _BLK_DOWNLOAD
            response = bytearray(8)
            SDO_STRUCT.pack_into(
                response, 0, RESPONSE_BLOCK_DOWNLOAD | CRC_SUPPORTED, self._index, self._subindex
            )
            response[4] = self.blksize
            self.send_response(response)
        elif subcommand == END_BLOCK_TRANSFER and self._state == _BLK_DOWNLOAD_END:
            self._block_download_end(data)
        else:
            raise SdoAbortedError(ABORT_INVALID_COMMAND_SPECIFIER)

    def _block_download_segment(self, data: bytes) -> None:
        seqno = data[0] & 0x7F
        last = bool(data[0] & NO_MORE_BLOCKS)
        if seqno == self._ackseq + 1 and not self._last_received:
            self._ackseq = seqno
            self._buffer.extend(data[1:8])
            self._last_received = last
        else:
            logger.info("Block download: segment %d after %d ignored", seqno, self._ackseq)
        if seqno >= self.blksize or last:
            # End of the sub-block: acknowledge the last segment received in sequence. The
            # client retransmits from the one after it (CiA 301 §7.2.4.3.9).
            response = bytearray(8)
            response[0] = RESPONSE_BLOCK_DOWNLOAD | BLOCK_TRANSFER_RESPONSE
            response[1] = self._ackseq
            response[2] = self.blksize
            self._ackseq = 0
            if self._last_received:
                self._state = _BLK_DOWNLOAD_END
            self.send_response(response)

    def _block_download_end(self, data: bytes) -> None:
        unused = (data[0] >> 2) & 0x7
        if unused:
            del self._buffer[-unused:]
        payload = bytes(self._buffer)
        self._buffer = bytearray()
        if self._size is not None and len(payload) != self._size:
            raise SdoAbortedError(ABORT_LENGTH_NOT_MATCHED)
        if self._client_crc:
            crc = self.crc_cls()
            crc.process(payload)
            (client_crc,) = struct.unpack_from("<H", data, 1)
            if crc.final() != client_crc:
                raise SdoAbortedError(ABORT_CRC_ERROR)
        self._write(self._index, self._subindex, payload)
        self._state = _IDLE
        response = bytearray(8)
        response[0] = RESPONSE_BLOCK_DOWNLOAD | END_BLOCK_TRANSFER
        self.send_response(response)

    # ---------------------------------------------------------------- block upload
    def block_upload(self, data: bytes) -> None:
        """Initiate (cs 0), end (cs 1), acknowledge a block (cs 2) or start (cs 3)."""
        command = data[0]
        subcommand = command & 0x3
        if subcommand == INITIATE_BLOCK_TRANSFER and not command & 0x18:
            self._begin(data)
            blksize, pst = data[4], data[5]
            if not 1 <= blksize <= _MAX_BLKSIZE:
                raise SdoAbortedError(ABORT_INVALID_BLOCK_SIZE)
            find_variable(self.od, self._index, self._subindex)
            payload = self._node.get_data(self._index, self._subindex, check_readable=True)
            if not payload:
                raise SdoAbortedError(ABORT_NO_DATA_AVAILABLE)
            if pst and len(payload) <= pst:
                # Protocol switch: answer as a plain (expedited or segmented) upload
                request = bytearray(data)
                request[0] = REQUEST_UPLOAD
                self.init_upload(bytes(request))
                return
            self._data = bytes(payload)
            self._pos = 0
            self._up_blksize = blksize
            self._state = _BLK_UPLOAD_START
            response = bytearray(8)
            SDO_STRUCT.pack_into(
                response,
                0,
                RESPONSE_BLOCK_UPLOAD | CRC_SUPPORTED | BLOCK_SIZE_SPECIFIED,
                self._index,
                self._subindex,
            )
            struct.pack_into("<L", response, 4, len(self._data))
            self.send_response(response)
        elif subcommand == START_BLOCK_UPLOAD and self._state == _BLK_UPLOAD_START:
            self._send_block()
        elif subcommand == BLOCK_TRANSFER_RESPONSE and self._state == _BLK_UPLOAD_ACK:
            ackseq, blksize = data[1], data[2]
            if ackseq > self._block_segments:
                raise SdoAbortedError(ABORT_INVALID_SEQUENCE_NUMBER)
            self._pos = min(self._block_start + ackseq * _SEGMENT_BYTES, len(self._data))
            if self._pos >= len(self._data):
                self._send_upload_end()
                return
            if not 1 <= blksize <= _MAX_BLKSIZE:
                raise SdoAbortedError(ABORT_INVALID_BLOCK_SIZE)
            if ackseq < self._block_segments:
                logger.info(
                    "Block upload: client acknowledged %d of %d segments, retransmitting",
                    ackseq,
                    self._block_segments,
                )
            self._up_blksize = blksize
            self._send_block()
        elif subcommand == END_BLOCK_TRANSFER and self._state == _BLK_UPLOAD_END:
            self._state = _IDLE
            self._data = b""
        else:
            raise SdoAbortedError(ABORT_INVALID_COMMAND_SPECIFIER)

    def _send_block(self) -> None:
        """Send up to ``blksize`` segments from the current position, the last one with c=1."""
        self._block_start = self._pos
        size = len(self._data)
        seqno = 0
        pos = self._pos
        while seqno < self._up_blksize and pos < size:
            seqno += 1
            chunk = self._data[pos : pos + _SEGMENT_BYTES]
            pos += len(chunk)
            frame = bytearray(8)
            frame[0] = seqno | (NO_MORE_BLOCKS if pos >= size else 0)
            frame[1 : 1 + len(chunk)] = chunk
            self.send_response(frame)
        self._block_segments = seqno
        self._state = _BLK_UPLOAD_ACK

    def _send_upload_end(self) -> None:
        size = len(self._data)
        last = size - _SEGMENT_BYTES * ((size - 1) // _SEGMENT_BYTES)
        crc = self.crc_cls()
        crc.process(self._data)
        response = bytearray(8)
        response[0] = RESPONSE_BLOCK_UPLOAD | ((_SEGMENT_BYTES - last) << 2) | END_BLOCK_TRANSFER
        struct.pack_into("<H", response, 1, crc.final())
        self._state = _BLK_UPLOAD_END
        self.send_response(response)

    # ---------------------------------------------------------------- misc
    def abort(self, abort_code: int = ABORT_GENERAL_ERROR) -> None:
        """Send an abort for the current transfer and drop it."""
        self._state = _IDLE
        self._data = b""
        data = struct.pack("<BHBL", RESPONSE_ABORTED, self._index, self._subindex, abort_code)
        self.send_response(data)

    def download(self, index: int, subindex: int, data: bytes, force_segment: bool = False) -> None:
        """Write locally (no bus) with the same checks as a write over the bus."""
        self._check_download(index, subindex, len(data))
        self._write(index, subindex, bytes(data))


def install(node: canopen.LocalNode) -> BlockSdoServer:
    """Replace ``node.sdo`` by a :class:`BlockSdoServer`, re-subscribing if already attached."""
    if node.id is None:
        raise ValueError("the node needs a node id")
    server = BlockSdoServer(0x600 + node.id, 0x580 + node.id, node)
    old = node.sdo
    if node.has_network():
        node.network.unsubscribe(old.rx_cobid, old.on_request)
        server.network = node.network
        node.network.subscribe(server.rx_cobid, server.on_request)
    node.sdo = server
    return server
