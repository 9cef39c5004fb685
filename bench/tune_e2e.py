"""Wall time of a whole `tune --sim` run, and the bus time its frames would take.

Logs every frame that crosses the virtual bus with a python-can listener, then computes how long
they would occupy a real bus at 500 kbit/s and 1 Mbit/s (11-bit frames, exact bit stuffing of
SOF..CRC, plus delimiters, ACK, EOF and 3 bits interframe space), against the minimum for the
same payload: the data frames alone (7 payload bytes each, same stuffing), with no protocol
handshakes. Targets: the run under 15 s wall; transfers within 3 % of the minimum.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import can

from canfftune.bus.network import network
from canfftune.bus.simulated import simulated_bus
from canfftune.config.profile import load_profile
from canfftune.drive.drive import Drive
from canfftune.motion.path import QuietReporter
from canfftune.workflow.run import Run, TuneOptions


def crc15(bits: list[int]) -> list[int]:
    crc = 0
    for b in bits:
        nxt = b ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    return [(crc >> (14 - i)) & 1 for i in range(15)]


def frame_bits(msg: can.Message) -> int:
    """Bits on the wire of one 11-bit data frame, stuffing counted exactly."""
    bits = [0]  # SOF
    bits += [(msg.arbitration_id >> (10 - i)) & 1 for i in range(11)]
    bits += [0, 0, 0]  # RTR, IDE, r0
    bits += [(msg.dlc >> (3 - i)) & 1 for i in range(4)]
    for byte in msg.data:
        bits += [(byte >> (7 - i)) & 1 for i in range(8)]
    bits += crc15(bits)
    stuffed, run, last = 0, 0, None
    for b in bits:
        run = run + 1 if b == last else 1
        last = b
        if run == 5:
            stuffed += 1
            last, run = 1 - b, 1  # the stuff bit starts a new run
    return len(bits) + stuffed + 1 + 2 + 7 + 3


def classify(frames: list[can.Message]) -> tuple[int, int]:
    """(bits of block-transfer data segments, bits of whole block transfers incl. handshakes).

    A block transfer runs from the client's initiate (0xC0..0xC6 download, 0xA0/0xA4 upload) to
    the end response; inside it, a frame of the sending side whose first byte carries the next
    sequence number (1..127, bit 7 = last) is a data segment.
    """
    seg = block = 0
    active, sender, expect = False, 0, 1
    for m in frames:
        b0 = m.data[0] if m.dlc else 0
        client = 0x600 <= m.arbitration_id < 0x680
        bits = frame_bits(m)
        if not active:
            if client and (b0 & 0xF9) == 0xC0:  # block download initiate
                active, sender, expect = True, m.arbitration_id, 1
            elif client and (b0 & 0xE3) == 0xA0:  # block upload initiate
                active, sender, expect = True, m.arbitration_id - 0x80, 1
            if active:
                block += bits
            continue
        block += bits
        if m.arbitration_id == sender and (b0 & 0x7F) == expect:
            seg += bits
            expect = 1 if b0 & 0x80 else expect % 127 + 1
        elif m.arbitration_id != sender:
            expect = 1
            if (not client and b0 == 0xA1) or (client and b0 == 0xA1):  # end response / ack
                active = False
    return seg, block


def main(profile: str = "profiles/paper-axis.toml") -> None:
    prof = load_profile(profile)
    frames: list[can.Message] = []
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        with simulated_bus([(Path(profile), None)]) as cfg:
            spy = can.Bus(interface="virtual", channel=cfg.channel)
            notifier = can.Notifier(spy, [frames.append])
            with network(cfg) as net:
                res = Run(
                    Drive(net, prof), TuneOptions(out_dir=Path(tmp)), QuietReporter()
                ).execute()
            notifier.stop()
            spy.shutdown()
        wall = time.perf_counter() - t0
    total_bits = sum(frame_bits(m) for m in frames)
    seg_bits, block_bits = classify(frames)
    assert res.tracking is not None
    print(f"profile {profile}: wall time {wall:.2f} s (target < 15 s)")
    print(f"frames {len(frames)}")
    for rate in (500_000, 1_000_000):
        print(
            f"  at {rate // 1000} kbit/s: all frames {total_bits / rate:.2f} s; block transfers "
            f"{block_bits / rate:.3f} s against the payload minimum {seg_bits / rate:.3f} s "
            f"(+{100 * (block_bits / seg_bits - 1):.2f} %)"
        )
    print(f"tracking ratio {res.tracking.ratio:.1f}x")


if __name__ == "__main__":
    main(*sys.argv[1:])
