"""Frame-level faults between the tool and the drive: lost, delayed, duplicated frames, corrupted
block-transfer CRCs, a node that goes silent, a tool-side bus that fails. Every run ends in a
guaranteed state (harness.check_guarantees); the retries make the light cases complete."""

from __future__ import annotations

import can
import pytest

from canfftune_sim.faults import At

from .harness import check_guarantees, plan, run

SEEDS = (1, 2, 3, 4)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("rate", [0.001, 0.01, 0.05], ids=["0.1%", "1%", "5%"])
def test_frames_lost_at_random(tmp_path, rate, seed):
    out = run(plan(seed=seed, drop=rate), tmp_path)
    check_guarantees(out, f"frames lost at random, {rate:.1%}")
    assert out.injected["drop"] > 0
    if not out.ok:
        assert out.step != "connect" or "no SDO answer" in out.line
        assert "SDO" in out.line, out.line
    if rate == 0.001:
        assert out.ok, out.line  # each loss is absorbed by a retry


@pytest.mark.parametrize("seed", (1, 2))
@pytest.mark.parametrize("rate", [0.01, 0.05], ids=["1%", "5%"])
def test_frames_duplicated(tmp_path, rate, seed):
    out = run(plan(seed=seed, duplicate=rate), tmp_path)
    check_guarantees(out, f"frames duplicated at random, {rate:.0%}")
    assert out.injected["duplicate"] > 0


@pytest.mark.parametrize("seed", (1, 2))
def test_frames_delayed_past_the_timeout(tmp_path, seed):
    # 0.3 % of the frames arrive 0.2 s late, after the tool's 0.15 s SDO timeout: the late
    # answers must not be taken for the answers of later requests
    out = run(plan(seed=seed, delay=0.003, delay_s=0.2), tmp_path)
    check_guarantees(out, "frames delayed 0.2 s (> SDO timeout), 0.3 %")
    assert out.injected["delay"] > 0


def test_frames_delayed_within_the_timeout(tmp_path):
    out = run(plan(seed=5, delay=0.005, delay_s=0.01), tmp_path)
    check_guarantees(out, "frames delayed 10 ms (< SDO timeout), 0.5 %")
    assert out.injected["delay"] > 0
    assert out.ok, out.line


# block transfers in a run: 1 program download, 2 recorder upload (test program),
# 3 + 4 (validation without FF), 5 (with FF: the drive holds the move already); a retry is
# the next ordinal (a table download that failed goes on in pieces: one transfer each)
@pytest.mark.parametrize(
    "ordinals,completes",
    [
        ((1,), True),
        ((2,), True),
        ((5,), True),
        ((1, 3, 5), True),
        ((1, 2, 3), True),
        ((2, 3, 4), True),
    ],
    ids=[
        "download-once",
        "upload-once",
        "last-upload-once",
        "every-download-once",
        "download-thrice",
        "upload-thrice",
    ],
)
def test_block_crc_corrupted(tmp_path, ordinals, completes):
    out = run(plan(corrupt_crc=ordinals), tmp_path)
    check_guarantees(
        out,
        "block transfer CRC corrupted once (restarted whole)"
        if len(ordinals) == 1 or ordinals == (1, 3, 5)
        else "block transfer CRC corrupted 3 times in a row (restarted; a table in pieces)",
    )
    # (a slow machine may time a transfer out and shift the ordinals: at least one was hit)
    assert 1 <= out.injected["crc"] <= len(ordinals)
    assert out.ok is completes, out.line
    if not completes:
        assert out.step == "probe" and "CRC" in out.line, out.line  # the first transfers


SILENT = {
    "at connect": At(),
    "at the backup": At(0x2001, 1, "read", 1),
    "at zeroing the gains": At(0x2001, 2, "write", 1),
    "at the program start": At(0x2011, 1, "write", 1),
    "mid-program": At(program_cycle=800),
    "at the recorder upload": At(0x2021, 0, "read", 1),
    "at writing the new gains": At(0x2001, 3, "write", 2),
    "at the last validation move": At(0x2011, 1, "write", 3),
}


@pytest.mark.parametrize("moment", SILENT)
def test_node_silent_from_a_moment(tmp_path, moment):
    out = run(plan(silent=SILENT[moment]), tmp_path, sdo_timeout_s=0.05, watchdog_s=0.3)
    check_guarantees(out, f"node silent from a chosen moment ({len(SILENT)} moments)")
    assert not out.ok and "no SDO answer" in out.line, out.line
    if moment in ("at connect", "at the backup"):
        assert "untouched" in out.line
    else:
        # the tool cannot reach the drive: it says so and names the backup; the drive's own
        # watchdog removed the torque; `canfftune restore` brought the old gains back
        assert "canfftune restore" in out.line and out.restored_by_command, out.line


#: the tool's SDO request that starts a program (0x2011:1 = 1)
START = bytes([0x2F, 0x11, 0x20, 0x01, 0x01, 0, 0, 0])


class BreakingBus(can.BusABC):
    """The tool's bus: its adapter fails (CanOperationError) from the n-th frame sent (or the
    first frame after the program start, ``nth`` = 0), for ``count`` frames (None: for good)."""

    def __init__(self, bus: can.BusABC, nth: int, count: int | None) -> None:
        self._bus, self.nth, self.count, self.sent = bus, nth, count, 0
        super().__init__(channel=bus.channel_info)

    def send(self, msg, timeout=None):  # noqa: ANN001 - python-can's signature
        self.sent += 1
        if self.nth == 0 and bytes(msg.data) == START:
            self.nth = self.sent + 1
        if 0 < self.nth <= self.sent and (self.count is None or self.sent < self.nth + self.count):
            raise can.CanOperationError("adapter unplugged (injected)")
        self._bus.send(msg, timeout)

    def _recv_internal(self, timeout):  # noqa: ANN001
        return self._bus.recv(timeout), False

    def shutdown(self) -> None:
        super().shutdown()
        self._bus.shutdown()


@pytest.mark.parametrize(
    "nth,count",
    [(5, None), (60, None), (0, None), (60, 1), (400, 3)],
    ids=[
        "at-connect-for-good",
        "in-a-download-for-good",
        "in-motion-for-good",
        "one-frame",
        "three-frames",
    ],
)
def test_tool_bus_lost(tmp_path, nth, count):
    out = run(None, tmp_path, tool_bus=lambda b: BreakingBus(b, nth, count), watchdog_s=0.3)
    if count is None:
        check_guarantees(out, "the tool's CAN adapter fails for good (lost bus)")
        assert not out.ok and "CAN error" in out.line, out.line
        if nth != 5:  # restored once the adapter is back
            assert out.restored_by_command, out.line
        if nth == 0:  # the axis was moving: the drive's own watchdog stopped it
            assert out.state == "FAULT", out.line
    else:
        check_guarantees(out, "the tool's CAN adapter fails for 1-3 frames")
        assert out.ok, out.line  # a frame that was not sent is sent again
