"""Every command with missing or contradictory options, unreadable files, a channel that does
not exist, an interface that is not installed: one line on stderr starting with "error:", no
traceback, exit 2 for usage errors and 1 for the rest (README "Exit codes")."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from click.testing import CliRunner

from canfftune.cli import main

from .summary import record

P = "profiles/paper-axis.toml"


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    f = {
        "dir": d / "a-dir",
        "binary": d / "binary.bin",
        "empty": d / "empty.csv",
        "notjson": d / "not.json",
        "notbackup": d / "other.json",
        "noprofile": d / "np.json",
        "badprofile": d / "bp.json",
        "wrongnode": d / "wn.json",
        "badobjects": d / "bo.json",
        "nosim": d / "nosim.toml",
        "trace": d / "t.csv",
        "nokt": d / "nokt.csv",
    }
    f["dir"].mkdir()
    f["binary"].write_bytes(b"\x00\xff\xd0\xcf\x11\xe0" * 20)
    f["empty"].write_text("")
    f["notjson"].write_text("{not json")
    f["notbackup"].write_text(json.dumps({"hello": 1}))
    backup = {
        "canfftune_backup": 1,
        "node_id": 1,
        "profile": P,
        "identity": {"vendor_id": 0xCAF, "product_code": 0xFEED01, "revision": 0x10000},
        "objects": {"kaff": {"index": 0x2001, "subindex": 1, "type": "real32", "value": 0.0}},
    }
    f["noprofile"].write_text(json.dumps({**backup, "profile": None}))
    f["badprofile"].write_text(json.dumps({**backup, "profile": str(d / "missing.toml")}))
    f["wrongnode"].write_text(json.dumps({**backup, "node_id": 5}))
    f["badobjects"].write_text(json.dumps({**backup, "objects": {"kaff": 3}}))
    f["nosim"].write_text(open(P).read().split("[sim]")[0])
    f["trace"].write_text(
        "t_s,velocity_rad_s,current_a\n"
        + "".join(f"{k / 2500},{(k % 50) - 25},{k % 7}\n" for k in range(400))
    )
    f["nokt"].write_text("t_s,velocity_rad_s,current_a\n0,1,2\n0.1,1,2\n")
    return f


# (arguments, exit code, words the line must contain)
CASES = [
    # tune
    (["tune"], 2, ["--profile", "--machine"]),
    (["tune", "--profile", P, "--machine", "profiles/sim-machine.toml"], 2, ["not both"]),
    (["tune", "--profile", "{dir}"], 2, ["is a directory"]),
    (["tune", "--profile", "nope.toml", "--sim"], 1, ["nope.toml", "cannot read"]),
    (["tune", "--profile", P, "--sim", "--interface", "virtual"], 2, ["--sim"]),
    (["tune", "--profile", P, "--sim", "--channel", "vcan0"], 2, ["--sim"]),
    (["tune", "--profile", P, "--seed", "3"], 2, ["--seed", "--sim"]),
    (["tune", "--profile", P, "--sim", "--dry-run", "--store"], 2, ["--dry-run", "--store"]),
    (["tune", "--profile", P, "--sim", "--out", "a", "--report", "b"], 2, ["--out", "--report"]),
    (["tune", "--profile", P, "--bitrate", "fast"], 2, ["--bitrate"]),
    (["tune", "--profile", P, "--frobnicate"], 2, ["No such option"]),
    (["tune", "--profile", "{nosim}", "--sim", "--dry-run"], 1, ["[sim]"]),
    (
        ["tune", "--profile", P, "--interface", "nosuchinterface", "--yes", "--dry-run"],
        1,
        ["nosuchinterface", "not available"],
    ),
    (
        ["tune", "--profile", P, "--interface", "pcan", "--yes", "--dry-run"],
        1,
        ["cannot open CAN bus pcan"],
    ),
    (
        [
            "tune",
            "--profile",
            P,
            "--interface",
            "socketcan",
            "--channel",
            "nosuch0",
            "--yes",
            "--dry-run",
        ],
        1,
        ["cannot open CAN bus socketcan:nosuch0"],
    ),
    (
        [
            "tune",
            "--profile",
            P,
            "--interface",
            "remote",
            "--channel",
            "127.0.0.1:1",
            "--yes",
            "--dry-run",
        ],
        1,
        ["cannot open CAN bus remote:127.0.0.1:1"],
    ),
    (
        [
            "tune",
            "--profile",
            P,
            "--interface",
            "virtual",
            "--channel",
            "nobody-listens",
            "--yes",
            "--dry-run",
        ],
        1,
        ["connect failed: no SDO answer from node 1", "untouched"],
    ),
    # identify
    (["identify"], 2, ["Missing argument 'TRACE'"]),
    (["identify", "{dir}"], 2, ["is a directory"]),
    (["identify", "missing.csv", "--kt-nm-per-a", "1"], 1, ["missing.csv", "cannot read"]),
    (["identify", "{binary}", "--kt-nm-per-a", "1"], 1, ["not a trace file"]),
    (["identify", "{empty}", "--kt-nm-per-a", "1"], 1, ["no header"]),
    (["identify", "{nokt}"], 2, ["--kt-nm-per-a"]),
    (["identify", "{trace}", "--kt-nm-per-a", "fast"], 2, ["--kt-nm-per-a"]),
    (["identify", "{trace}", "--kt-nm-per-a", "1", "--current", "both"], 2, ["--current"]),
    (["identify", "{trace}", "--kt-nm-per-a", "1", "--cutoff-hz", "-5"], 2, ["'--cutoff-hz'"]),
    (["identify", "{trace}", "--kt-nm-per-a", "nan"], 1, ["Kt"]),
    (["identify", "{trace}", "--profile", "{nosim}", "--cutoff-hz", "2000"], 2, ["'--cutoff-hz'"]),
    # restore
    (["restore"], 2, ["Missing argument 'BACKUP'"]),
    (["restore", "missing.json", "--sim"], 1, ["missing.json", "cannot use this backup"]),
    (["restore", "{dir}"], 2, ["is a directory"]),
    (["restore", "{notjson}", "--sim"], 1, ["cannot use this backup"]),
    (["restore", "{notbackup}", "--sim"], 1, ["not a canfftune backup"]),
    (["restore", "{noprofile}", "--sim"], 1, ["names no profile", "--profile"]),
    (["restore", "{badprofile}", "--sim"], 1, ["missing.toml", "cannot read"]),
    (["restore", "{wrongnode}", "--sim"], 1, ["node 5"]),
    (["restore", "{badobjects}", "--sim"], 1, ["backup object 'kaff'"]),
    (["restore", "{noprofile}", "--sim", "--interface", "virtual"], 2, ["--sim"]),
    (["restore", "{badprofile}", "--interface", "nosuchinterface"], 1, ["missing.toml"]),
    # sim
    (["sim"], 2, ["Missing option '--profile'"]),
    (
        ["sim", "--profile", "nope.toml", "--interface", "virtual", "--channel", "x"],
        1,
        ["cannot serve", "nope.toml"],
    ),
    (["sim", "--profile", P, "--interface", "nosuchinterface"], 1, ["not available"]),
    (
        ["sim", "--profile", "{nosim}", "--interface", "virtual", "--channel", "x"],
        1,
        ["no [sim] table"],
    ),
    (
        ["sim", "--profile", P, "--interface", "remote", "--channel", "ftp://x"],
        1,
        ["remote channel"],
    ),
    (
        ["sim", "--profile", P, "--interface", "remote", "--channel", "10.255.255.1:1"],
        1,
        ["cannot serve"],
    ),
    # the hub binds 127.0.0.1 only: an address of all interfaces is refused, not served
    (
        ["sim", "--profile", P, "--interface", "remote", "--channel", "0.0.0.0:54799"],
        1,
        ["only on this machine"],
    ),
    # the group
    (["frobnicate"], 2, ["No such command 'frobnicate'"]),
    (["--frobnicate"], 2, ["No such option"]),
]


def _ids(case):
    return " ".join(case[0])[:60]


@pytest.mark.parametrize("args,code,words", CASES, ids=[_ids(c) for c in CASES])
def test_bad_command_line(files, args, code, words):
    argv = [a.format(**{k: str(v) for k, v in files.items()}) for a in args]
    r = CliRunner().invoke(main, argv)
    record("command lines (bad options and files)", False)
    assert "Traceback" not in r.output + r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert len(errors) == 1 and errors[0] == lines[-1], r.stderr
    assert r.exit_code == code, (r.exit_code, r.stderr)
    for w in words:
        assert w in errors[0], errors[0]
    assert not any(ln.startswith(("Usage:", "Try ")) for ln in lines), r.stderr


@pytest.mark.parametrize(
    "command", ["identify {trace} --profile {binary}", "tune --profile {binary} --sim --dry-run"]
)
def test_binary_profile_is_a_profile_error(files, command):
    r = CliRunner().invoke(main, command.format(**{k: str(v) for k, v in files.items()}).split())
    assert r.exit_code == 1 and r.stderr.startswith("error: ") and "binary.bin" in r.stderr


def test_interface_warnings_do_not_reach_stderr():
    # python-can's pcan module logs a warning at import: the CLI keeps stderr to one line
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "canfftune",
            "tune",
            "--profile",
            P,
            "--interface",
            "pcan",
            "--yes",
            "--dry-run",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 1
    assert p.stderr.strip().splitlines() == [p.stderr.strip()], p.stderr
    assert p.stderr.startswith("error: cannot open CAN bus pcan")
