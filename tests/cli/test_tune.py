"""The whole commissioning run through the real CLI against the simulated drive."""

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from canfftune.cli import main, options
from tests.helpers import drive_on_bus, run_dir, sim_truth


def tune(*args):
    r = CliRunner().invoke(main, ["tune", "--sim", *map(str, args), "--json"])
    return r


def error_line(stderr):
    """The one error line (progress lines on stderr are fine); no traceback."""
    assert "Traceback" not in stderr
    lines = [ln for ln in stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, stderr
    return lines[0]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = {}
    for name in ("paper-axis", "paper-axis-noisy", "vertical-axis"):
        d = tmp_path_factory.mktemp(name)
        r = tune("--profile", f"profiles/{name}.toml", "--out", d)
        assert r.exit_code == 0, r.output + r.stderr
        out[name] = json.loads(r.stdout)
    return out


@pytest.mark.parametrize(
    "name,rtol,mf_rtol,cut",
    [
        ("paper-axis", 0.005, 0.005, 50),
        ("paper-axis-noisy", 0.01, 0.02, 30),
        ("vertical-axis", 0.01, 0.02, 30),
    ],
)
def test_accuracy_and_tracking(runs, name, rtol, mf_rtol, cut):
    doc = runs[name]
    truth = sim_truth(f"profiles/{name}.toml")
    for k, v in truth.items():
        tol = mf_rtol if k == "Mf_nm" else rtol
        assert doc["parameters"][k] == pytest.approx(v, rel=tol), k
    assert doc["tracking"]["ratio"] >= cut, doc["tracking"]
    assert doc["tracking"]["peak_after_counts"] < doc["tracking"]["peak_before_counts"]


@pytest.mark.parametrize("name,cut", [("paper-axis", 300), ("paper-axis-noisy", 100)])
def test_lead_compensation_cuts_the_tracking_error_by_hundreds(runs, name, cut):
    doc = runs[name]
    loop = doc["current_loop"]
    # from the probe move where it tells the loop precisely (noise-free), else from the test
    # program's command (canfftune/workflow/moves.py)
    source = {"paper-axis": "probe", "paper-axis-noisy": "identified"}[name]
    assert loop["source"] == source and loop["lead_applied"] is True
    # the sim's 2*Tkt, within four standard errors (the 95 % interval misses it for 1 seed in 20)
    assert abs(loop["tau_s"] - 0.0008) <= 4 * loop["tau_stderr_s"], loop
    # the lead written is the identified loop's: tau plus half a cycle, in cycles
    assert doc["written"]["ff_lead"] == pytest.approx(loop["tau_s"] * 2500 + 0.5, rel=1e-6)
    assert doc["tracking"]["ratio"] >= cut, doc["tracking"]


def test_repeat_runs_the_program_several_times_in_one_recording(tmp_path):
    r = tune("--profile", "profiles/paper-axis-noisy.toml", "--repeat", 2, "--out", tmp_path)
    assert r.exit_code == 0, r.stderr
    doc = json.loads(r.stdout)
    assert "2 times" in r.stderr
    single = 14885  # samples of the paper program (tests/identify/test_scurve.py)
    assert doc["fit"]["samples"] + doc["fit"]["samples_excluded"] == 2 * single - 1
    truth = sim_truth("profiles/paper-axis-noisy.toml")
    for k, v in truth.items():
        assert doc["parameters"][k] == pytest.approx(v, rel=0.01), k


def test_designed_program_is_printed_and_identifies(tmp_path):
    r = tune("--profile", "profiles/paper-axis-designed.toml", "--out", tmp_path)
    assert r.exit_code == 0, r.stderr
    assert "designed from the limits" in r.stderr and "segment 3" in r.stderr
    doc = json.loads(r.stdout)
    for k, v in sim_truth("profiles/paper-axis-designed.toml").items():
        assert doc["parameters"][k] == pytest.approx(v, rel=0.005), k


def test_json_shape_and_files(runs):
    doc = runs["paper-axis"]
    assert {"parameters", "stderr", "gains", "fit", "tracking", "files"} <= set(doc)
    assert set(doc["tracking"]) == {
        "peak_before_counts",
        "peak_after_counts",
        "ratio",
        "rms_before_counts",
        "rms_after_counts",
    }
    for key in ("trace", "backup", "report"):
        with open(doc["files"][key]):
            pass
    backup = json.loads(open(doc["files"]["backup"]).read())
    assert backup["canfftune_backup"] == 2
    assert {o["name"] for o in backup["objects"]} >= {"kaff", "kb", "kfff", "kc"}


def test_trace_reidentifies_offline_to_the_same_numbers(runs):
    doc = runs["paper-axis-noisy"]
    r = CliRunner().invoke(
        main,
        [
            "identify",
            doc["files"]["trace"],
            "--profile",
            "profiles/paper-axis-noisy.toml",
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    off = json.loads(r.stdout)
    for k, v in doc["parameters"].items():
        assert off["parameters"][k] == pytest.approx(v, rel=1e-9)


def test_written_gains_read_back_equal(runs):
    doc = runs["paper-axis"]
    for k, v in doc["written"].items():
        assert np.float32(doc["gains"][k]["value"]) == np.float32(v)


def test_dry_run_moves_nothing(tmp_path):
    r = tune("--profile", "profiles/paper-axis.toml", "--dry-run", "--out", tmp_path)
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["tracking"] is None and doc["files"]["trace"] is None
    assert (run_dir(tmp_path) / "backup.json").exists()


def test_limits_refused_before_motion(tmp_path):
    text = (
        open("profiles/paper-axis.toml").read().replace("travel_rad = 400.0", "travel_rad = 100.0")
    )
    p = tmp_path / "short.toml"
    p.write_text(text)
    r = tune("--profile", p, "--out", tmp_path / "o")
    assert r.exit_code == 1
    assert "exceeds the profile's limits" in error_line(r.stderr)
    assert not list((tmp_path / "o").glob("*/trace.csv"))


def test_identity_mismatch_refused(tmp_path):
    text = open("profiles/paper-axis.toml").read()
    text = text.replace("\nseed = 1\n", "\nseed = 1\nproduct_code = 0x0BAD\n")
    assert "0x0BAD" in text
    p = tmp_path / "other.toml"
    p.write_text(text)
    r = tune("--profile", p, "--out", tmp_path / "o")
    assert r.exit_code == 1
    line = error_line(r.stderr)
    assert "product_code" in line and "untouched" in line


def test_gain_limit_refused_and_rolled_back(tmp_path):
    text = open("profiles/paper-axis.toml").read().replace("kc = 10000.0", "kc = 100.0")
    p = tmp_path / "tight.toml"
    p.write_text(text)
    r = tune("--profile", p, "--out", tmp_path / "o")
    assert r.exit_code == 1
    line = error_line(r.stderr)
    assert "kc" in line and "old gains restored" in line
    run = run_dir(tmp_path / "o")
    assert (run / "trace.csv").exists() and (run / "backup.json").exists()


def test_declining_the_confirmation_moves_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(options, "has_terminal", lambda: True)  # CliRunner's stdin is none
    earlier = {"kaff": 40.0, "kb": 2.0, "kfff": 100.0, "kc": 500.0}
    with drive_on_bus(Path("profiles/paper-axis.toml"), earlier) as (sim, channel):
        args = ["tune", "--profile", "profiles/paper-axis.toml", "--interface", "virtual"]
        args += ["--channel", channel, "--out", str(tmp_path)]
        r = CliRunner().invoke(main, args, input="n\n")
        assert r.exit_code == 1, r.stderr
        assert error_line(r.stderr) == (
            "error: declined: nothing moved; drive left untouched (nothing was written or moved)"
        )
        assert sim.state.name == "SWITCH_ON_DISABLED"
        # nothing but the bus log of what the tool saw (and sent: SDO reads only)
        assert [p.name for p in run_dir(tmp_path).iterdir()] == ["bus.blf"]
