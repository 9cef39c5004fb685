"""What a newcomer trips over (issue 15, items 5-12), through the real command line: errors
that point the right way, output that keeps its units. Each check is a usage error or a tiny
offline job, so a subprocess costs only the tool's start."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from canfftune.cli import main
from canfftune.traces.trace import read_trace

ROOT = Path(__file__).resolve().parents[2]
PROFILE = str(ROOT / "profiles" / "paper-axis.toml")

#: a backup as a run writes it (format 2: needs no profile)
BACKUP = {
    "canfftune_backup": 2,
    "drive": "paper-axis",
    "identity": {"product_code": 0x00FEED01, "revision": 0x00010000, "vendor_id": 0x0CAF},
    "node_id": 1,
    "objects": [{"index": 0x2001, "name": "kaff", "subindex": 1, "type": "real32", "value": 0.0}],
}


def cli(*args: str, cwd: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """``canfftune ARGS`` in a subprocess without a terminal, in ``cwd``, with no python-can
    configuration (HOME is ``cwd``, no ``CAN_*`` variables) unless ``env`` adds some."""
    base = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    base |= {"HOME": str(cwd), **(env or {})}
    return subprocess.run(
        [sys.executable, "-m", "canfftune", *args],
        cwd=cwd,
        env=base,
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=60,
    )


def error_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.startswith("error:")]


# --- item 5: no interface given is a usage error that says how to give one ------------------
NO_BUS_CONFIG = {"CAN_INTERFACE": None, "CAN_CHANNEL": None, "CAN_BITRATE": None}


def test_no_interface_given_is_a_usage_error_that_says_how(tmp_path):
    p = cli("tune", "--profile", PROFILE, "--channel", "vcan0", "--yes", cwd=tmp_path)
    assert p.returncode == 2, p.stderr
    assert error_lines(p.stderr) == [
        "error: no CAN interface given: pass --interface (e.g. socketcan, pcan, remote, "
        "virtual), set CAN_INTERFACE, or name one in python-can's configuration file (~/.canrc) "
        "(see 'canfftune tune --help')"
    ]


@pytest.mark.parametrize(
    "args,env,says",
    [
        (["--channel", "54701"], {}, "no CAN interface given: pass --interface"),
        ([], {"CAN_INTERFACE": "remote"}, "CAN interface remote needs a channel: pass --channel"),
        (["--interface", "remote", "--channel", "54701"], {}, "needs --channel HOST:PORT"),
    ],
)
def test_no_usable_interface_is_a_usage_error(tmp_path, args, env, says):
    env = NO_BUS_CONFIG | {"HOME": str(tmp_path)} | env
    r = CliRunner().invoke(main, ["tune", "--profile", PROFILE, *args, "--yes"], env=env)
    assert r.exit_code == 2, r.stderr
    (line,) = error_lines(r.stderr)
    assert says in line and line.endswith("(see 'canfftune tune --help')"), line
    assert "TypeError" not in r.stderr and "None" not in line


def test_restore_and_scan_word_it_like_tune(tmp_path):
    backup = tmp_path / "backup.json"
    backup.write_text(json.dumps(BACKUP))
    for cmd in (["restore", str(backup)], ["scan"]):
        env = NO_BUS_CONFIG | {"HOME": str(tmp_path)}
        r = CliRunner().invoke(main, [*cmd, "--channel", "vcan0"], env=env)
        assert r.exit_code == 2, r.stderr
        assert error_lines(r.stderr)[0].startswith("error: no CAN interface given: pass --inter")


def test_socketcan_without_the_kernel_says_how_to_make_vcan0(tmp_path):
    if Path("/sys/class/net/vcan0").exists():
        pytest.skip("this machine has vcan0")
    r = CliRunner().invoke(
        main, ["scan", "--interface", "socketcan", "--channel", "vcan0", "--wait-s", "0.05"]
    )
    assert r.exit_code == 1, r.stderr
    assert "ip link add dev vcan0 type vcan" in error_lines(r.stderr)[0]


# --- item 6: nobody to confirm ---------------------------------------------------------------
def test_no_terminal_and_no_yes_is_a_usage_error_before_the_bus_opens(tmp_path):
    p = cli("tune", "--profile", PROFILE, "--interface", "virtual", cwd=tmp_path)
    assert p.returncode == 2, p.stderr
    assert error_lines(p.stderr) == [
        "error: no terminal to confirm: pass --yes (see 'canfftune tune --help')"
    ]
    assert not (tmp_path / "canfftune-runs").exists() or not any(
        (tmp_path / "canfftune-runs").iterdir()
    )


# --- item 7: profile errors that name the mistake ---------------------------------------------
def _profile_with(tmp_path: Path, old: str, new: str) -> str:
    text = Path(PROFILE).read_text()
    assert old in text
    f = tmp_path / "p.toml"
    f.write_text(text.replace(old, new, 1))
    return str(f)


@pytest.mark.parametrize(
    "old,new,says",
    [
        (
            "velocity_rad_s = 250.0",
            "velocty_rad_s = 250.0",
            "limits.velocty_rad_s: unknown key (did you mean 'velocity_rad_s'?)",
        ),
        ("[limits]\n", "[limit]\n", "limit: unknown table; did you mean 'limits'?"),
        ("node_id = 1", 'node_id = "one"', "drive.node_id = 'one': expected an integer 1..127"),
    ],
)
def test_profile_mistakes_are_named(tmp_path, old, new, says):
    path = _profile_with(tmp_path, old, new)
    r = CliRunner().invoke(main, ["tune", "--sim", "--profile", path])
    assert r.exit_code == 1, r.stderr
    (line,) = error_lines(r.stderr)
    assert line.startswith(f"error: {path}: {says}"), line
    assert "{" not in line  # no table dumped


def test_a_machine_file_given_as_profile_says_use_machine(tmp_path):
    machine = str(ROOT / "profiles" / "sim-machine.toml")
    r = CliRunner().invoke(main, ["tune", "--sim", "--profile", machine])
    assert r.exit_code == 1
    assert error_lines(r.stderr) == [
        f"error: {machine}: this is a machine file ([[axis]] tables): use --machine"
    ]


# --- item 8: trace errors name the file, the line and the flag; --json always answers --------
def _trace_csv(tmp_path: Path, rows: int = 400) -> Path:
    f = tmp_path / "trace.csv"
    lines = ["# kt_nm_per_a: 0.5", "t_s,velocity_rad_s,current_a"]
    lines += [f"{k / 2500},{k % 7 - 3},{0.25 * (k % 5)}" for k in range(rows)]
    f.write_text("\n".join(lines) + "\n")
    return f


def test_a_truncated_trace_names_its_last_line(tmp_path):
    f = _trace_csv(tmp_path)
    f.write_bytes(f.read_bytes()[:-5])  # cut inside the last row
    r = CliRunner().invoke(main, ["identify", str(f), "--json"])
    assert r.exit_code == 1, r.stderr
    (line,) = error_lines(r.stderr)
    assert line.startswith(f"error: {f}: line 402: '0.1596,") and "cut short" in line, line
    assert "usecols" not in r.stderr
    assert json.loads(r.stdout)["error"]["cause"] == line.removeprefix("error: ")


def test_a_nan_names_file_line_and_column(tmp_path):
    f = _trace_csv(tmp_path)
    text = f.read_text().splitlines()
    text[9] = "0.0032,nan,0.5"  # line 10 of the file
    f.write_text("\n".join(text) + "\n")
    r = CliRunner().invoke(main, ["identify", str(f)])
    assert r.exit_code == 1
    assert error_lines(r.stderr) == [
        f"error: {f}: line 10: velocity_rad_s = nan; repair the trace, or mark such samples "
        "valid = 0"
    ]


def test_a_bad_cutoff_is_a_usage_error_naming_the_flag_before_anything_loads(tmp_path):
    r = CliRunner().invoke(main, ["identify", str(tmp_path / "none.csv"), "--cutoff-hz", "-5"])
    assert r.exit_code == 2
    assert "'--cutoff-hz': -5.0 is not in the range" in error_lines(r.stderr)[0]
    r = CliRunner().invoke(main, ["identify", str(_trace_csv(tmp_path)), "--cutoff-hz", "2000"])
    assert r.exit_code == 2
    assert "'--cutoff-hz': 2000 Hz: must be below half" in error_lines(r.stderr)[0]


def test_tune_json_prints_the_error_object_when_the_run_fails(tmp_path):
    path = _profile_with(tmp_path, "node_id = 1", 'node_id = "one"')
    r = CliRunner().invoke(main, ["tune", "--sim", "--profile", path, "--json"])
    assert r.exit_code == 1
    err = json.loads(r.stdout)["error"]
    assert set(err) == {"step", "cause", "drive_state", "gains_restored", "exit_code"}
    assert err["drive_state"] == "untouched" and "drive.node_id = 'one'" in err["cause"]


# --- item 12: a start that waits for nothing it does not need ---------------------------------
def test_the_command_line_loads_no_numerics_bus_or_rich_until_a_command_runs(tmp_path):
    heavy = ("numpy", "scipy", "can", "canopen", "rich", "canfftune_sim")
    code = f"import sys, canfftune.cli\nprint(','.join(m for m in {heavy!r} if m in sys.modules))"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert p.stdout.strip() == ""


def test_bare_canfftune_prints_help_without_error(tmp_path):
    p = cli(cwd=tmp_path)
    assert p.returncode == 0 and p.stderr == ""
    assert p.stdout.startswith("Usage: canfftune") and "error:" not in p.stdout
    # each command's summary is a whole phrase (the sim's was cut at "(e.g.")
    assert "sim       Serve the simulated drive of a profile on a CAN bus until Ctrl-C." in p.stdout


# --- items 9-11: one run with a report, read as a newcomer reads it --------------------------
@pytest.fixture(scope="module")
def reported(tmp_path_factory):
    """``tune --sim --report`` (tables on stdout, not a terminal): its output and run folder,
    with every figure the report drew (captured before it was closed)."""
    pytest.importorskip("matplotlib")
    from canfftune.workflow import report

    figures = {}
    save = report._save

    def keep(fig, path):
        fig.canvas.draw()
        figures[path.name] = (
            [(ax.get_window_extent(), ax.get_legend()) for ax in fig.axes if ax.get_legend()],
            [ax.get_ylabel() for ax in fig.axes],
            [line.get_label() for ax in fig.axes for line in ax.get_lines()],
        )
        return save(fig, path)

    parent = tmp_path_factory.mktemp("report")
    mp = pytest.MonkeyPatch()
    mp.setattr(report, "_save", keep)
    try:
        r = CliRunner().invoke(main, ["tune", "--sim", "--profile", PROFILE, "--report", parent])
    finally:
        mp.undo()
    assert r.exit_code == 0, r.stderr
    (run,) = parent.iterdir()
    return r.stdout, run, figures


def test_tables_keep_units_and_whole_values_when_piped(reported):
    out, run, _ = reported
    assert "│ peak [counts] │" in out and "│ peak [rad]    │" in out and "RMS [counts]" in out
    assert "peak [counts]" in out.split("Validations with feedforward")[1]
    assert re.search(r"│ \d+x │", out) and not re.search(r"e[+-]\d+x", out)  # 3938x
    assert "…" not in out  # no cell cut short
    (line,) = [ln for ln in out.splitlines() if ln.startswith("trace ")]
    assert line.endswith("stored: no; drive READY TO SWITCH ON") and str(run) in line


def test_validation_traces_hold_no_made_up_current(reported):
    _, run, _ = reported
    header = [ln for ln in (run / "validation_before.csv").read_text().splitlines()[:20]]
    assert "t_s,velocity_rad_s,position_rad,position_demand_rad" in header
    r = CliRunner().invoke(main, ["identify", str(run / "validation_before.csv")])
    assert r.exit_code == 1
    (line,) = error_lines(r.stderr)
    assert line.startswith(f"error: {run / 'validation_before.csv'}: no current column")


def test_legends_sit_beside_the_data_and_the_figures_show_what_was_missing(reported):
    _, _, figures = reported
    assert set(figures) == {"fit.png", "recording.png", "tracking.png"}
    for name, (legends, _, _) in figures.items():
        assert legends, name
        for axes_box, legend in legends:
            assert not axes_box.overlaps(legend.get_window_extent()), name
    _, ylabels, _ = figures["tracking.png"]
    assert ylabels == ["tracking error [counts]", "with feedforward, zoomed [counts]"]
    _, _, lines = figures["recording.png"]
    assert {"velocity actual", "velocity demand", "current measured"} <= set(lines)
    # the test program records the command only where the probe could not tell the current
    # loop precisely (canfftune/workflow/moves.py): not on the noise-free paper axis
    assert "current command" not in lines


def test_identify_plots_a_saved_trace(reported, tmp_path):
    _, run, _ = reported
    r = CliRunner().invoke(
        main, ["identify", str(run / "trace.csv"), "--plot", str(tmp_path / "p"), "--json"]
    )
    assert r.exit_code == 0, r.stderr
    plots = json.loads(r.stdout)["plots"]
    assert [Path(p).name for p in plots] == ["recording.png", "fit.png"]
    for p in plots:
        assert Path(p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_validation_without_ff_records_until_the_axis_settled(reported):
    out, run, _ = reported
    tr = read_trace(run / "validation_before.csv")
    demand, actual = tr.get("position_demand_rad"), tr.get("position_rad")
    e = demand - actual
    stop = int(np.flatnonzero(np.diff(demand))[-1]) + 1
    last, band = slice(-int(0.1 * 2500), None), 0.05 * np.max(np.abs(e))
    assert np.all(np.abs(e[last]) <= band)  # the last 0.1 s inside the 5 % band
    assert np.ptp(actual[last]) < band  # and no faster than that band in 0.1 s
    assert (tr.t_s[-1] - tr.t_s[stop]) > 1.0  # the old recording ended 0.15 s after the stop
    assert "the validation without feedforward settled" in out
