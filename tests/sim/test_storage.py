"""The simulated drive's 0x1010 groups (what each saves, after a power cycle), its flash write
time (the store answered late, requests meanwhile answered after it, in order), its injected
EMCYs and the heartbeat consumer's record 0x2FF1."""

from __future__ import annotations

import struct

import can
import pytest

from canfftune_sim.faults import At, Emcy, FaultPlan
from canfftune_sim.options import DriveOptions

from .test_node import SAVE_SIGNATURE, bench, sdo_raw, set_raw

NO_FLASH_TIME = DriveOptions(store_time_s=0.0)


def _change_one_of_each(node, value: float) -> None:
    set_raw(node, 0x2001, 1, value)  # a feedforward gain (manufacturer, application)
    set_raw(node, 0x6066, 0, int(value))  # following error time out (device profile)
    set_raw(node, 0x1016, 1, (100 << 16) | int(value))  # heartbeat consumer (communication)


@pytest.mark.parametrize(
    "sub,kept",
    [
        (1, {"gain", "profile", "communication"}),
        (2, {"communication"}),
        (3, {"gain", "profile"}),
        (4, {"gain"}),
    ],
)
def test_each_group_saves_its_parameters(sub, kept):
    with bench(options=NO_FLASH_TIME) as b:
        _change_one_of_each(b.node, 7.0)
        set_raw(b.node, 0x1010, sub, SAVE_SIGNATURE)
        _change_one_of_each(b.node, 9.0)
        b.drive.power_cycle()
        now = {
            "gain": sdo_raw(b.node, 0x2001, 1) == 7.0,
            "profile": sdo_raw(b.node, 0x6066) == 7,
            "communication": sdo_raw(b.node, 0x1016, 1) == (100 << 16) | 7,
        }
        assert {k for k, v in now.items() if v} == kept
        assert [s for _, s in b.drive.storage.log] == [sub]


def test_writing_the_flash_takes_its_time_and_requests_wait():
    with bench(options=DriveOptions(store_time_s=0.8)) as b:
        host = b.world.host_bus()
        t0 = b.world.now
        save = bytes([0x23, 0x10, 0x10, 0x03]) + struct.pack("<I", SAVE_SIGNATURE)
        host.send(can.Message(arbitration_id=0x601, data=save, is_extended_id=False))
        read = bytes([0x40, 0x41, 0x60, 0, 0, 0, 0, 0])
        host.send(can.Message(arbitration_id=0x601, data=read, is_extended_id=False))
        b.world.clock.sleep(1.0)
        answers = [m for m in b.frames() if m.arbitration_id == 0x581]
        assert [m.data[0] for m in answers] == [0x60, 0x4B]  # the save first, then the read
        assert answers[0].timestamp - t0 == pytest.approx(0.8, abs=1e-3)
        assert answers[1].timestamp >= answers[0].timestamp


def test_an_injected_emcy_and_a_fault_with_its_register():
    plan = FaultPlan(emcys=(Emcy(At(0x6041, 0, "read", 1), 0x4210, 0x08),
                            Emcy(At(0x6041, 0, "read", 2), 0x2310, 0x03, fault=True)))  # fmt: skip
    with bench(faults=plan) as b:
        sdo_raw(b.node, 0x6041)
        sdo_raw(b.node, 0x6041)
        emcy = [bytes(m.data[:3]) for m in b.frames() if m.arbitration_id == 0x81]
        assert emcy == [b"\x10\x42\x08", b"\x10\x23\x03"]
        assert b.drive.state.name == "FAULT" and sdo_raw(b.node, 0x603F) == 0x2310


def test_the_heartbeat_consumer_record():
    with bench(options=DriveOptions(abort_connection=3)) as b:
        set_raw(b.node, 0x1016, 1, (127 << 16) | 150)
        b.node.state = "OPERATION ENABLED"
        host = b.world.host_bus()
        for _ in range(4):
            host.send(can.Message(arbitration_id=0x77F, data=b"\x05", is_extended_id=False))
            last = b.world.now
            b.world.clock.sleep(0.05)
        b.world.clock.sleep(0.3)
        assert sdo_raw(b.node, 0x2FF1, 1) == pytest.approx(last, abs=1e-6)
        assert sdo_raw(b.node, 0x2FF1, 2) - sdo_raw(b.node, 0x2FF1, 1) == pytest.approx(0.15)
        assert sdo_raw(b.node, 0x2FF1, 3) == pytest.approx(b.world.now, abs=1e-3)
        assert b.drive.state.name == "QUICK_STOP_ACTIVE"
