"""`--store` through `canfftune tune --sim`: one 0x1010 group (application by default, never
"all" unless asked), a timeout long enough for the flash (the simulated drive takes 0.8 s to
write it, longer than an SDO timeout), never resent blindly after a lost answer, and after the
run's own settings are back (so they are not saved)."""

from __future__ import annotations

import json

import pytest

from canfftune_sim.canbus import HostBus
from canfftune_sim.node import SimDrive

from .guest_helpers import error_line, fast_profile, patched_sessions, tune

#: the gains an earlier commissioning stored in the drive (SimAxis names)
EARLIER = {"kaff": 40.0, "kb": 2.0, "kfff": 100.0, "kc": 500.0, "ff_lead_cycles": 1.0}


def _power_on_again(drive: SimDrive) -> dict[str, float]:
    """The drive as a power cycle leaves it (what it stored), its gains."""
    with drive.lock:
        drive._reset()
    return drive.gains()


def _run(tmp_path, monkeypatch, *args, **profile_tables):
    made = patched_sessions(
        monkeypatch, setup=lambda s: s.drive.preset_gains(dict(EARLIER), store=True)
    )
    r = tune("--profile", fast_profile(tmp_path, **profile_tables), "--out", tmp_path, *args)
    return r, made[0].drive


def _new_gains(r) -> dict[str, float]:
    w = json.loads(r.stdout)["written"]
    return {"kaff": w["kaff"], "kb": w["kb"], "kfff": w["kfff"], "kc": w["kc"]}


def test_store_saves_the_application_parameters_after_the_flash_is_written(tmp_path, monkeypatch):
    r, drive = _run(tmp_path, monkeypatch, "--store")
    assert r.exit_code == 0, r.stderr
    assert [sub for _, sub in drive.storage.log] == [3]
    said = " ".join(r.stderr.split())
    assert "saving the application parameters (0x1010:3) in non-volatile memory (up to 5 s)" in said
    assert "saved: the drive answered after 0.80 s" in said  # the sim's flash: 0.8 s
    after = _power_on_again(drive)
    assert {n: after[n] for n in ("kaff", "kb", "kfff", "kc")} == pytest.approx(_new_gains(r))
    assert json.loads(r.stdout)["stored"] is True


def test_the_communication_group_keeps_no_gain(tmp_path, monkeypatch):
    r, drive = _run(tmp_path, monkeypatch, "--store", "--store-group", "communication")
    assert r.exit_code == 0, r.stderr
    assert [sub for _, sub in drive.storage.log] == [2]
    said = " ".join(r.stderr.split())
    assert "note: 0x1010:2 saves the communication parameters as they are now too" in said
    assert _power_on_again(drive)["kaff"] == EARLIER["kaff"]  # the gains were not saved


def test_save_all_stores_the_drives_own_supervision_settings_not_the_runs(tmp_path, monkeypatch):
    r, drive = _run(tmp_path, monkeypatch, "--store", "--store-group", "all")
    assert r.exit_code == 0, r.stderr
    assert [sub for _, sub in drive.storage.log] == [1]
    stored = drive.storage.communication  # also the SYNC and PDO objects (a CSP-capable drive)
    assert stored[(0x1017, 0)] == 0 and stored[(0x1016, 1)] == 0
    after = _power_on_again(drive)
    assert after["kaff"] == pytest.approx(_new_gains(r)["kaff"])
    assert drive.std.consumer_heartbeat == 0 and drive.std.abort_connection == 1


def test_a_manufacturer_group_by_its_subindex(tmp_path, monkeypatch):
    r, drive = _run(tmp_path, monkeypatch, "--store", canopen={"store": 4})
    assert r.exit_code == 0, r.stderr
    assert [sub for _, sub in drive.storage.log] == [4]
    assert _power_on_again(drive)["kaff"] == pytest.approx(_new_gains(r)["kaff"])


def test_a_group_the_drive_cannot_save_is_refused_before_anything_moves(tmp_path, monkeypatch):
    r, drive = _run(tmp_path, monkeypatch, "--store", "--store-group", "5")
    assert r.exit_code == 1
    assert error_line(r.stderr).startswith(
        "error: check failed: node 1 cannot save the manufacturer group 5 parameters (SDO abort "
    )
    assert not drive.storage.log and "drive left untouched" in r.stderr


def test_a_lost_answer_is_asked_about_before_the_save_is_sent_again(tmp_path, monkeypatch):
    """The drive's answer to the save is lost on the bus: the tool waits its 5 s, asks the
    drive (a read of 0x1010:3), and only when the drive answers sends the save once more."""
    real, dropped = HostBus.deliver, []

    def lossy(self, msg):  # noqa: ANN001
        if msg.arbitration_id == 0x581 and bytes(msg.data[:4]) == b"\x60\x10\x10\x03":
            if not dropped:
                dropped.append(msg.timestamp)
                return
        real(self, msg)

    monkeypatch.setattr(HostBus, "deliver", lossy)
    r, drive = _run(tmp_path, monkeypatch, "--store")
    assert r.exit_code == 0, r.stderr
    assert dropped and [sub for _, sub in drive.storage.log] == [3, 3]
    (t1, _), (t2, _) = drive.storage.log
    assert t2 - t1 == pytest.approx(5.0, abs=0.05)  # the store timeout, then the question
    reads = [
        (op, i, s)
        for op, i, s, _ in drive.requests
        if (i, s) == (0x1010, 3) and op in ("read", "write")
    ]
    assert reads[-3:] == [("write", 0x1010, 3), ("read", 0x1010, 3), ("write", 0x1010, 3)]
    assert "(sent again after a lost answer)" in " ".join(r.stderr.split())


def test_a_timeout_shorter_than_the_flash_fails_the_store(tmp_path, monkeypatch):
    r, drive = _run(tmp_path, monkeypatch, "--store", canopen={"store_timeout_s": 0.5})
    assert r.exit_code == 1
    line = error_line(r.stderr)
    assert line.startswith(
        "error: store failed: saving the application parameters (0x1010:3): no answer within 0.5 s"
    ), line
    assert "the save is not confirmed" in line and "old gains restored" in line


def test_a_csp_drive_never_saves_its_communication_parameters(tmp_path):
    r = tune("--profile", "profiles/paper-axis-csp.toml", "--store", "--store-group", "all")
    assert r.exit_code == 1
    assert error_line(r.stderr) == (
        "error: check failed: --store would save the all parameters (0x1010:1) of a CSP drive, "
        "and with them the tool's PDO mapping: store the application parameters; drive left "
        "untouched (nothing was written or moved)"
    )
