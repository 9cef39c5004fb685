"""Drive-level faults: SDO aborts on every object the tool touches, reads and writes, once and
for good; a node reset (boot-up) mid-run; a following error + EMCY mid-program; refused CiA 402
transitions; a recorder that never finishes; gains that read back different; an axis that
moves or a drive in Fault before the run. Every run ends in a guaranteed state."""

from __future__ import annotations

import re

import pytest

from canfftune_sim.faults import Abort as AbortRule
from canfftune_sim.faults import At

from .harness import check_guarantees, plan, run

#: every object a tune run reads or writes (measured on a clean run of the fast axis), by name
READS = {
    "identity vendor id": (0x1018, 1),
    "identity product code": (0x1018, 2),
    "identity revision": (0x1018, 3),
    "kaff": (0x2001, 1),
    "kb": (0x2001, 2),
    "kfff": (0x2001, 3),
    "kc": (0x2001, 4),
    "program_status": (0x2011, 2),
    "program_position": (0x2011, 4),
    "recorder_status": (0x2020, 5),
    "recorder_count": (0x2020, 6),
    "recorder_data": (0x2021, 0),
    "statusword": (0x6041, 0),
    "velocity_actual": (0x606C, 0),
}
WRITES = {
    "kaff": (0x2001, 1),
    "kb": (0x2001, 2),
    "kfff": (0x2001, 3),
    "kc": (0x2001, 4),
    "program_table": (0x2010, 0),
    "program_control": (0x2011, 1),
    "recorder_channels": (0x2020, 1),
    "recorder_length": (0x2020, 2),
    "recorder_trigger": (0x2020, 3),
    "recorder_control": (0x2020, 4),
    "controlword": (0x6040, 0),
    "modes_of_operation": (0x6060, 0),
}
CASES = [(op, name) for op, table in (("read", READS), ("write", WRITES)) for name in table]


@pytest.mark.parametrize("times", [1, None], ids=["once", "for-good"])
@pytest.mark.parametrize("op,name", CASES, ids=[f"{op}-{name}" for op, name in CASES])
def test_sdo_abort_from_the_first_access(tmp_path, op, name, times):
    index, sub = (READS if op == "read" else WRITES)[name]
    out = run(plan(aborts=(AbortRule(index, sub, op, times=times),)), tmp_path)
    check_guarantees(
        out,
        f"SDO abort on an object from its first access, {op}"
        f" ({len(READS) if op == 'read' else len(WRITES)} objects, once and for "
        "good)",
    )
    assert out.injected["abort"] >= 1
    assert not out.ok, "an abort is the drive's refusal: never retried"
    assert "SDO abort 0x06060000 (access failed due to a hardware error) on " in out.line
    assert f"0x{index:04X}:{sub}" in out.line, out.line


#: aborts later in the run, once: the n-th access
LATER = {
    "statusword read during the program": AbortRule(0x6041, 0, "read", nth=12, times=1),
    "program status read during the program": AbortRule(0x2011, 2, "read", nth=2, times=1),
    "new kaff written": AbortRule(0x2001, 1, "write", nth=2, times=1),
    "validation recorder upload": AbortRule(0x2021, 0, "read", nth=2, times=1),
    "last validation start": AbortRule(0x2011, 1, "write", nth=3, times=1),
    "store parameters": AbortRule(0x1010, 3, "write", nth=1, times=1),  # application (default)
}


@pytest.mark.parametrize("moment", LATER)
def test_sdo_abort_later_in_the_run(tmp_path, moment):
    out = run(plan(aborts=(LATER[moment],)), tmp_path, opts={"store": True})
    check_guarantees(out, f"SDO abort later in the run, once ({len(LATER)} moments)")
    assert out.injected["abort"] == 1 and not out.ok and "SDO abort" in out.line, out.line
    assert "old gains restored" in out.line, out.line


RESETS = {
    "at the backup": At(0x2001, 2, "read", 1),
    "mid-program": At(program_cycle=800),
    "after writing the new gains": At(0x2001, 4, "write", 2),
    "in the last validation move": At(0x2011, 1, "write", 3),
}


@pytest.mark.parametrize("moment", RESETS)
def test_node_reset_mid_run(tmp_path, moment):
    out = run(plan(reset=RESETS[moment]), tmp_path)
    check_guarantees(out, f"node reset (boot-up) mid-run ({len(RESETS)} moments)")
    assert out.injected["reset"] == 1
    assert not out.ok and "reset itself (boot-up message)" in out.line, out.line


FAULTS = {
    "early in the test program": At(program_cycle=1000),  # after the hold and the probe
    "late in the test program": At(program_cycle=2000),
    "at a validation start": At(0x2011, 1, "write", 2),
}


@pytest.mark.parametrize("moment", FAULTS)
def test_following_error_and_emcy_mid_program(tmp_path, moment):
    out = run(plan(fault=FAULTS[moment]), tmp_path)
    check_guarantees(out, "EMCY + Fault (following error) mid-program")
    assert out.state == "FAULT" and not out.ok
    assert "drive left FAULT (error code 0x8611, EMCY 0x8611)" in out.line, out.line


REFUSALS = {
    "enable voltage (shutdown)": [("SWITCH_ON_DISABLED", "READY_TO_SWITCH_ON")],
    "switch on": [("READY_TO_SWITCH_ON", "SWITCHED_ON")],
    "enable operation": [("SWITCHED_ON", "OPERATION_ENABLED")],
    "disable (shutdown from Operation Enabled)": [("OPERATION_ENABLED", "READY_TO_SWITCH_ON")],
    "disable (shutdown and disable voltage from Operation Enabled)": [
        ("OPERATION_ENABLED", "READY_TO_SWITCH_ON"),
        ("OPERATION_ENABLED", "SWITCH_ON_DISABLED"),
    ],
}


@pytest.mark.parametrize("which", REFUSALS)
def test_drive_refuses_a_cia402_transition(tmp_path, which):
    out = run(plan(refuse=tuple(REFUSALS[which])), tmp_path)
    check_guarantees(out, f"drive refuses a CiA 402 transition ({len(REFUSALS) + 1} kinds)")
    if which.startswith("disable"):
        # the tool removes the torque another way (disable voltage, quick stop + disable
        # voltage) and goes on
        assert out.ok, out.line
    else:
        assert not out.ok and "refused the transition" in out.line, out.line
    assert out.injected["refuse"] >= 1


def test_drive_refuses_quick_stop_in_the_rollback(tmp_path):
    # a fault while the program runs (an abort on a status poll) makes the tool stop the axis
    # from Operation Enabled: quick stop refused, the program stop and shutdown still work
    out = run(
        plan(
            refuse=(("OPERATION_ENABLED", "QUICK_STOP_ACTIVE"),),
            aborts=(AbortRule(0x2011, 2, "read", nth=2, times=1),),
        ),
        tmp_path,
    )
    check_guarantees(out, f"drive refuses a CiA 402 transition ({len(REFUSALS) + 1} kinds)")
    assert out.injected["refuse"] == 1
    assert not out.ok and "drive left READY TO SWITCH ON, old gains restored" in out.line


def test_recorder_never_finishes(tmp_path):
    out = run(plan(recorder_stall=1000), tmp_path)
    check_guarantees(out, "recorder never finishes")
    assert out.injected["stall"] >= 1
    # the first recording is the probe move's
    assert not out.ok and out.step == "probe" and "recorder did not finish" in out.line
    assert re.search(r"\d+ of \d+ samples", out.line), out.line


def test_gains_clamped_by_the_drive(tmp_path):
    out = run(plan(gain_clamp=600.0), tmp_path)
    check_guarantees(out, "gains read back different from what was written (drive clamps)")
    assert out.injected["clamp"] >= 1
    assert not out.ok and out.step == "write" and "reads back 600.0" in out.line, out.line
    assert "old gains restored" in out.line


@pytest.mark.parametrize("reads", [1, 2])
def test_gains_read_back_stale(tmp_path, reads):
    out = run(plan(stale_reads=reads), tmp_path)
    check_guarantees(out, "gains read back stale after a write (1 or 2 reads)")
    assert out.injected["stale"] >= 1
    if reads == 1:
        assert out.ok, out.line  # read once more: the drive applied the write a read later
    else:
        assert not out.ok and "reads back" in out.line and "old gains restored" in out.line


def test_axis_moving_before_the_run(tmp_path):
    out = run(plan(velocity_counts_s=50_000.0), tmp_path)
    check_guarantees(out, "axis not at standstill before the run")
    assert not out.ok and out.step == "check" and "the axis is moving" in out.line
    assert "untouched" in out.line


def test_drive_in_fault_before_the_run(tmp_path):
    out = run(plan(fault=At()), tmp_path)
    check_guarantees(out, "drive in Fault before the run")
    assert not out.ok and out.step == "check" and "drive is in FAULT" in out.line
    assert "untouched" in out.line and out.state == "FAULT"
