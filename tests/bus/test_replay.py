"""SDO transfers reassembled from logged frames (CiA 301 block upload), scripted byte by byte:
segments kept up to each acknowledgement, the rest re-sent, the CRC checked; an aborted
transfer dropped."""

from __future__ import annotations

import struct

import can
from canopen.sdo.base import SdoBase

from canfftune.bus.replay import sdo_transfers


def _m(cob: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=cob, data=data.ljust(8, b"\0"), is_extended_id=False)


def _crc(data: bytes) -> int:
    c = SdoBase.crc_cls()
    c.process(data)
    return c.final()


def _upload(data: bytes, lose: int | None = None) -> list[can.Message]:
    """A block upload of ``data`` from node 1 in sub-blocks of 4 segments; segment ``lose``
    (1-based, of the first sub-block) is lost once: the client acknowledges the segment
    before it, and the node sends the rest again."""
    segs = [data[i : i + 7] for i in range(0, len(data), 7)]
    out = [
        _m(0x601, bytes([0xA4, 0x21, 0x20, 0x00, 4, 0])),
        _m(0x581, bytes([0xC6, 0x21, 0x20, 0x00]) + struct.pack("<I", len(data))),
    ]
    out.append(_m(0x601, bytes([0xA3])))
    pos, first = 0, True
    while pos < len(segs):
        block = segs[pos : pos + 4]
        got = len(block)
        for k, s in enumerate(block, 1):
            last = pos + k == len(segs)
            if first and lose == k:
                got = k - 1
                continue  # lost: the client keeps the ones before
            # after a lost one the node still sends the rest; the client drops them
            out.append(_m(0x581, bytes([(0x80 if last else 0) | k]) + s.ljust(7, b"\0")))
        out.append(_m(0x601, bytes([0xA2, got, 4])))
        pos += got
        first = False
    unused = 7 * len(segs) - len(data)
    out.append(_m(0x581, bytes([0xC1 | unused << 2]) + struct.pack("<H", _crc(data))))
    out.append(_m(0x601, bytes([0xA1])))
    return out


DATA = bytes(range(40)) * 2  # 80 bytes: 12 segments, the last with 3 bytes


def test_a_block_upload_is_reassembled_and_its_crc_checked():
    (t,) = sdo_transfers(_upload(DATA), 1)
    assert (t.kind, t.index, t.subindex, t.data, t.crc_ok) == ("upload", 0x2021, 0, DATA, True)


def test_segments_after_a_lost_one_are_taken_from_the_repetition():
    (t,) = sdo_transfers(_upload(DATA, lose=2), 1)
    assert t.data == DATA and t.crc_ok


def test_a_wrong_crc_is_reported_and_an_aborted_transfer_dropped():
    frames = _upload(DATA)
    frames[-2] = _m(0x581, bytes([0xC1 | (7 * 12 - 80) << 2, 0x12, 0x34]))
    (t,) = sdo_transfers(frames, 1)
    assert not t.crc_ok
    aborted = _upload(DATA)[:5] + [_m(0x601, bytes([0x80, 0x21, 0x20, 0]) + bytes(4))]
    assert sdo_transfers(aborted + _upload(DATA[:10]), 1)[0].data == DATA[:10]


def test_expedited_downloads_confirmed_by_the_node():
    frames = [
        _m(0x601, bytes([0x2F, 0x20, 0x20, 0x01, 0x1F])),
        _m(0x581, bytes([0x60, 0x20, 0x20, 0x01])),
    ]
    frames += [_m(0x601, bytes([0x2F, 0x20, 0x20, 0x02, 7]))]  # never confirmed
    (t,) = sdo_transfers(frames, 1)
    assert (t.kind, t.index, t.subindex, t.data) == ("download", 0x2020, 1, b"\x1f")
    assert sdo_transfers(frames, 2) == []  # another node's channel


def _download(data: bytes, lose: int | None = None) -> list[can.Message]:
    """A block download of ``data`` to node 1 (the program table) in sub-blocks of 4 segments;
    segment ``lose`` of the first sub-block is lost once: the node acknowledges the one before,
    the tool sends the rest again."""
    segs = [data[i : i + 7] for i in range(0, len(data), 7)]
    out = [
        _m(0x601, bytes([0xC6, 0x10, 0x20, 0x00]) + struct.pack("<I", len(data))),
        _m(0x581, bytes([0xA4, 0x10, 0x20, 0x00, 4])),
    ]
    pos, first = 0, True
    while pos < len(segs):
        block, got = segs[pos : pos + 4], len(segs[pos : pos + 4])
        for k, s in enumerate(block, 1):
            if first and lose == k:
                got = k - 1
                continue
            out.append(_m(0x601, bytes([(0x80 if pos + k == len(segs) else 0) | k]) + s))
        out.append(_m(0x581, bytes([0xA2, got, 4])))
        pos, first = pos + got, False
    unused = 7 * len(segs) - len(data)
    out.append(_m(0x601, bytes([0xC1 | unused << 2]) + struct.pack("<H", _crc(data))))
    out.append(_m(0x581, bytes([0xA1])))
    return out


def test_a_block_download_is_reassembled_from_the_segments_the_node_kept():
    for lose in (None, 3):
        (t,) = sdo_transfers(_download(DATA, lose), 1)
        assert (t.kind, t.index, t.data, t.crc_ok) == ("download", 0x2010, DATA, True)
    unconfirmed = _download(DATA)[:-1]  # the node never confirmed the end: not complete
    assert sdo_transfers(unconfirmed + _upload(DATA[:10]), 1)[0].kind == "upload"
