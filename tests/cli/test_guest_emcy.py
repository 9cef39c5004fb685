"""The EMCY policy through `canfftune tune --sim`, one test per class: the simulated drive sends
an EMCY mid-program (FaultPlan.emcys) and the run goes on with a warning in the summary, or
stops with one line naming the EMCY and is rolled back."""

from __future__ import annotations

import json

import pytest

from canfftune.drive.emcy import EmcyClass, classify, describe
from canfftune_sim.faults import At, Emcy, FaultPlan

from .guest_helpers import error_line, fast_profile, patched_sessions, tune

MID_PROGRAM = At(program_cycle=1500)


def _run(tmp_path, monkeypatch, *emcys, **profile_tables):
    made = patched_sessions(monkeypatch, faults=FaultPlan(emcys=emcys))
    r = tune("--profile", fast_profile(tmp_path, **profile_tables), "--out", tmp_path)
    assert made[0].drive.faults.injected["emcy"] == len(emcys)
    return r, made[0].drive


def test_a_temperature_warning_is_shown_and_the_run_goes_on(tmp_path, monkeypatch):
    r, drive = _run(tmp_path, monkeypatch, Emcy(MID_PROGRAM, 0x4210, 0x08))
    assert r.exit_code == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["notes"] == [
        "warning: EMCY 0x4210 (excess temperature device), error register 0x08 (temperature)"
    ]
    assert doc["tracking"]["ratio"] > 100 and drive.state.name == "READY_TO_SWITCH_ON"


def test_a_notice_without_error_bits_is_a_warning(tmp_path, monkeypatch):
    r, _ = _run(tmp_path, monkeypatch, Emcy(MID_PROGRAM, 0xFF01, 0x00))
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["notes"] == [
        "warning: EMCY 0xFF01 (Device Specific), error register 0x00 (none)"
    ]


def test_an_error_without_a_fault_stops_the_run(tmp_path, monkeypatch):
    """Over-current reported (generic + current bits) while the drive keeps running: the
    tool stops at its next exchange and rolls back."""
    r, drive = _run(tmp_path, monkeypatch, Emcy(MID_PROGRAM, 0x2310, 0x03))
    assert r.exit_code == 1
    assert error_line(r.stderr) == (
        "error: excite failed: EMCY 0x2310 (continuous over-current), error register 0x03 "
        "(generic, current) from node 1: the EMCY policy stops the run; drive left SWITCH ON "
        "DISABLED, old gains restored"
    )
    assert drive.state.name == "SWITCH_ON_DISABLED" and drive.std.consumer_heartbeat == 0


def test_a_fault_stops_the_run(tmp_path, monkeypatch):
    r, drive = _run(tmp_path, monkeypatch, Emcy(MID_PROGRAM, 0x8611, 0x21, fault=True))
    assert r.exit_code == 1
    line = error_line(r.stderr)
    assert line.startswith(
        "error: excite failed: EMCY 0x8611 (following error), error register 0x21 (generic, "
        "device profile) from node 1: the EMCY policy stops the run; drive left FAULT"
    ), line
    assert drive.state.name == "FAULT" and drive.std.abort_connection == 1  # written back


def test_the_warning_mask_is_the_profiles(tmp_path, monkeypatch):
    """With voltage bits among the warnings, an under-voltage notice does not stop the run."""
    r, _ = _run(
        tmp_path,
        monkeypatch,
        Emcy(MID_PROGRAM, 0x3220, 0x04),
        canopen={"emcy_warning_mask": 0x0C},
    )
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["notes"][0].startswith("warning: EMCY 0x3220 ")


@pytest.mark.parametrize(
    "code,register,kind",
    [
        (0x0000, 0x00, EmcyClass.RESET),
        (0x4210, 0x08, EmcyClass.WARNING),
        (0x4210, 0x09, EmcyClass.STOP),  # temperature and generic: an error
        (0x8130, 0x11, EmcyClass.STOP),
        (0xFF00, 0x00, EmcyClass.WARNING),
        (0x5000, 0x80, EmcyClass.STOP),  # manufacturer bit
    ],
)
def test_classify(code, register, kind):
    assert classify(code, register, 0x08) is kind


def test_describe_names_code_and_register_bits():
    assert describe(0x8130, 0x11) == (
        "EMCY 0x8130 (life guard or heartbeat error), error register 0x11 (generic, communication)"
    )
