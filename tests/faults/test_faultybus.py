"""The fault layer itself and the tool's SDO exchange, frame by frame: the CRC corruption hits
exactly the end frame of the chosen block transfer, frame decisions do not depend on timing, a
late or duplicated answer is never taken for the answer to another request (duplicated frames
themselves: ``tests/sim/test_session.py``)."""

from __future__ import annotations

import struct

import can
import canopen
import pytest
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from canfftune.drive.drive import Drive
from canfftune.drive.table import ProgramTable
from canfftune.errors import CanfftuneError, DriveTimeout
from canfftune.planning.trajectory import hold
from canfftune_sim.faults import FaultPlan, FaultState
from canfftune_sim.session import INTERFACE

from .harness import FAST_PROFILE, PRESET, sim_on_bus


@pytest.fixture
def bench():
    """A SimDrive (fault plan set per test) and a plain canopen client on a fresh channel."""
    made = []

    def make(plan: FaultPlan):
        ctx = sim_on_bus(plan, None)
        session = ctx.__enter__()
        net = canopen.Network()
        net.NOTIFIER_CYCLE = 0.02
        net.connect(interface=INTERFACE, channel=session.channel)
        made.append((ctx, net))
        return session.drive, net

    yield make
    for ctx, net in made:
        net.disconnect()
        ctx.__exit__(None, None, None)


def _client(net: canopen.Network) -> canopen.RemoteNode:
    node = canopen.RemoteNode(1, canopen.ObjectDictionary())
    net.add_node(node)
    node.sdo.RESPONSE_TIMEOUT = 0.2
    return node


def test_upload_crc_corrupted_once_then_clean(bench):
    sim, net = bench(FaultPlan(corrupt_crc=(1,)))
    node = _client(net)
    table = struct.pack("<100i", *range(100))
    node.sdo.download(0x2010, 0, table)  # segmented: not a block transfer, not counted
    with pytest.raises(SdoCommunicationError, match="CRC"):
        with node.sdo.open(0x2010, 0, "rb", block_transfer=True) as f:
            f.read()
    with node.sdo.open(0x2010, 0, "rb", block_transfer=True) as f:
        assert f.read() == table
    assert sim.faults.injected["crc"] == 1


def test_download_crc_corrupted_is_refused_by_the_drive(bench):
    sim, net = bench(FaultPlan(corrupt_crc=(1,)))
    node = _client(net)
    table = struct.pack("<1000i", *range(1000))
    with pytest.raises(SdoAbortedError) as exc:
        with node.sdo.open(0x2010, 0, "wb", size=len(table), block_transfer=True) as f:
            f.write(table)
    assert exc.value.code == 0x05040004
    assert len(sim.table) == 0  # nothing was taken
    with node.sdo.open(0x2010, 0, "wb", size=len(table), block_transfer=True) as f:
        f.write(table)
    assert sim.table.tobytes() == table and sim.faults.injected["crc"] == 1


def test_frame_decisions_depend_on_content_and_occurrence_not_on_order():
    a, b = FaultState(FaultPlan(seed=7, drop=0.3), 1), FaultState(FaultPlan(seed=7, drop=0.3), 1)
    frames = [
        can.Message(arbitration_id=0x601, data=bytes([0x40, k, 0x20, 1, 0, 0, 0, 0]))
        for k in range(200)
    ]
    polls = [can.Message(arbitration_id=0x601, data=bytes([0x40, 0x41, 0x60, 0, 0, 0, 0, 0]))]
    # b sees extra poll frames in between (thread timing): the same data frames are lost
    lost_a = [k for k, m in enumerate(frames) if not a.frames(m, "rx")[0]]
    lost_b = []
    for k, m in enumerate(frames):
        for p in polls * (k % 3):
            b.frames(p, "rx")
        if not b.frames(m, "rx")[0]:
            lost_b.append(k)
    assert lost_a == lost_b and 30 < len(lost_a) < 90
    other = FaultState(FaultPlan(seed=8, drop=0.3), 1)
    assert [k for k, m in enumerate(frames) if not other.frames(m, "rx")[0]] != lost_a


def _drive(bench):
    sim, net = bench(FaultPlan())
    return sim, Drive(net, FAST_PROFILE, sdo_timeout_s=0.1, retries=2)


def test_late_answer_for_another_object_is_skipped(bench):
    sim, drive = _drive(bench)
    sdo = drive.node.sdo
    real_send = sdo.send_request

    def send(request):  # a late answer to an earlier read of the statusword arrives first
        sdo.responses.put(bytes([0x4B, 0x41, 0x60, 0x00, 0x27, 0x06, 0, 0]))
        real_send(request)

    sdo.send_request = send
    assert drive.read("kaff") == PRESET["kaff"]


def test_stale_write_answer_never_confirms_a_lost_write(bench):
    # canopen's own download takes any "download response" (0x60) as its answer; the drive
    # layer wants the object's index in it, so a write that never arrived is not confirmed
    sim, drive = _drive(bench)
    sdo = drive.node.sdo
    sdo.send_request = lambda request: sdo.responses.put(
        bytes([0x60, 0x01, 0x20, 0x02, 0, 0, 0, 0])
    )  # lost request; kb's old answer arrives
    with pytest.raises(DriveTimeout, match="no SDO answer .* writing kaff"):
        drive.write("kaff", 1.0)
    assert sim.gains()["kaff"] == PRESET["kaff"]


def test_start_is_not_sent_twice_after_a_lost_answer(bench):
    # the drive starts the program but its answer is lost: the tool asks the recorder
    # (armed -> recording) instead of sending the start again
    sim, drive = _drive(bench)
    table = ProgramTable(drive)
    traj = hold(1000.0, 0.5)
    table.load_program(traj)
    table.arm_recorder(["position_actual"], len(traj))
    drive.enable()
    sdo = drive.node.sdo
    real_send = sdo.send_request
    dropped = []

    def send(request):
        real_send(request)
        if request[:4] == bytes([0x2F, 0x11, 0x20, 0x01]) and not dropped:
            dropped.append(request)
            sdo.responses.get(timeout=1.0)  # the drive answered: lose that answer

    sdo.send_request = send
    table.start_program()
    starts = [r for r in sim.requests if r == ("value", 0x2011, 1, 1)]
    assert dropped and len(starts) == 1
    drive.disable()


def test_check_ready_refuses_a_program_someone_else_runs(bench):
    sim, drive = _drive(bench)
    table = ProgramTable(drive)
    traj = hold(1000.0, 30.0)  # long enough to still run when the check reads it
    table.load_program(traj)
    drive.enable()
    # simulated time passes only while the tool waits: the program is still running
    table.start_program()
    with pytest.raises(CanfftuneError, match="playing a program"):
        drive.check_ready()
    drive.disable()
