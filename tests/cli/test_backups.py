"""Backups are never lost: each run writes its own run folder, a backup file is created
exclusively, and a backup restores from any folder without a profile (format 2)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from canfftune.cli import main
from canfftune.errors import BackupError
from canfftune.traces.files import write_new
from tests.helpers import drive_on_bus

PROFILE = Path("profiles/paper-axis.toml").resolve()
EARLIER = {"kaff": 40.0, "kb": 2.0, "kfff": 100.0, "kc": 500.0, "ff_lead_cycles": 1.0}


def _invoke(*args: object) -> tuple[int, str, str]:
    r = CliRunner().invoke(main, [str(a) for a in args])
    return r.exit_code, r.stdout, r.stderr


@pytest.mark.parametrize("flag", ["--out", "--report"])
def test_two_runs_into_one_folder_keep_both_backups(tmp_path, flag):
    for _ in range(2):
        code, out, err = _invoke(
            "tune", "--sim", "--profile", PROFILE, "--dry-run", "--json", flag, tmp_path
        )
        assert code == 0, err
    runs = sorted(p for p in tmp_path.iterdir() if p.is_dir())
    assert len(runs) == 2 and all(r.name.startswith("paper-axis-") for r in runs)
    docs = [json.loads((r / "backup.json").read_text()) for r in runs]
    assert all(d["canfftune_backup"] == 2 for d in docs)
    assert docs[0]["created"] != docs[1]["created"]


def test_a_backup_file_is_never_replaced(tmp_path):
    p = write_new(tmp_path / "backup.json", b"first")
    with pytest.raises(FileExistsError):
        write_new(p, b"second")
    assert p.read_bytes() == b"first" and [f.name for f in tmp_path.iterdir()] == ["backup.json"]


def test_restore_from_another_folder_without_a_profile(tmp_path, monkeypatch):
    with drive_on_bus(PROFILE, EARLIER) as (sim, channel):
        bus = ("--interface", "virtual", "--channel", channel)
        code, out, err = _invoke(
            "tune", "--profile", PROFILE, *bus, "--yes", "--dry-run", "--json", "--out", tmp_path
        )
        assert code == 0, err
        backup = Path(json.loads(out)["files"]["backup"])
        doc = json.loads(backup.read_text())
        assert doc["canfftune_backup"] == 2 and doc["bus"]["channel"] == channel
        assert {o["name"] for o in doc["objects"]} == {"kaff", "kb", "kfff", "kc", "ff_lead"}
        assert all({"index", "subindex", "type", "value"} <= set(o) for o in doc["objects"])
        sim.preset_gains({k: 0.0 for k in EARLIER}, store=False)  # someone changed them
        elsewhere = tmp_path / "elsewhere"
        elsewhere.mkdir()
        monkeypatch.chdir(elsewhere)  # no profiles/ here, and the backup names none we use
        code, out, err = _invoke("restore", backup, *bus)
        assert code == 0, err
        assert "restored and read back" in out
        now = sim.gains()
        assert {k: now[k] for k in EARLIER} == EARLIER


def test_restore_checks_the_objects_against_a_given_profile(tmp_path):
    doc = {
        "canfftune_backup": 2,
        "node_id": 1,
        "identity": {"vendor_id": 0xCAF, "product_code": 0xFEED01, "revision": 0x10000},
        "objects": [{"name": "kaff", "index": 0x2001, "subindex": 9, "type": "real32", "value": 1}],
    }
    p = tmp_path / "b.json"
    p.write_text(json.dumps(doc))
    code, _, err = _invoke("restore", p, "--profile", PROFILE, "--sim")
    assert code == 1 and "backup object 'kaff'" in err and "maps the same way" in err, err


def test_a_version_1_backup_still_restores_with_its_profile(tmp_path):
    with drive_on_bus(PROFILE, EARLIER) as (sim, channel):
        doc = {
            "canfftune_backup": 1,
            "node_id": 1,
            "profile": str(PROFILE),
            "identity": {"vendor_id": 0xCAF, "product_code": 0xFEED01, "revision": 0x10000},
            "objects": {"kc": {"index": 0x2001, "subindex": 4, "type": "real32", "value": 7.0}},
        }
        p = tmp_path / "old.json"
        p.write_text(json.dumps(doc))
        code, out, err = _invoke("restore", p, "--interface", "virtual", "--channel", channel)
        assert code == 0, err
        assert sim.gains()["kc"] == 7.0


def test_a_broken_backup_is_one_clean_error(tmp_path):
    from canfftune.workflow.backup import backup_from_dict

    with pytest.raises(BackupError, match="not a canfftune backup"):
        backup_from_dict({"canfftune_backup": 3}, "x.json")
    with pytest.raises(BackupError, match="holds 'a', not a real32 value"):
        backup_from_dict(
            {
                "canfftune_backup": 2,
                "node_id": 1,
                "identity": {"vendor_id": 1, "product_code": 2, "revision": 3},
                "objects": [
                    {"name": "kb", "index": 0x2001, "subindex": 2, "type": "real32", "value": "a"}
                ],
            },
            "x.json",
        )
