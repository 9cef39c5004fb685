import json
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from canfftune.cli import main
from canfftune.traces.trace import make_trace, write_trace
from tests.helpers import FS, PAPER, model_current, paper_program

PROFILE = "profiles/paper-axis.toml"


@pytest.fixture(scope="module")
def trace_file(tmp_path_factory):
    traj = paper_program()
    rng = np.random.default_rng(3)
    i = model_current(traj, **PAPER) + rng.normal(0, 0.05, traj.velocity_rad_s.size)
    tr = make_trace(
        {"t_s": traj.t_s, "velocity_rad_s": traj.velocity_rad_s, "current_a": i},
        {"kt_nm_per_a": "0.5", "fs_hz": str(FS)},
    )
    return write_trace(tmp_path_factory.mktemp("tr") / "trace.csv", tr)


def run(*args):
    return CliRunner().invoke(main, list(map(str, args)))


def test_identify_json_with_profile(trace_file):
    r = run("identify", trace_file, "--profile", PROFILE, "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    p = out["parameters"]
    assert p["J_kgm2"] == pytest.approx(PAPER["j"], rel=0.01)
    assert p["B_nms_per_rad"] == pytest.approx(PAPER["b"], rel=0.01)
    assert p["Mf_nm"] == pytest.approx(PAPER["mf"], rel=0.01)
    assert p["Ma_nm"] == pytest.approx(PAPER["ma"], rel=0.01)
    assert set(out["stderr"]) == set(p)
    assert set(out["gains"]) == {"kaff", "kb", "kfff", "kc", "ff_lead"}  # the drive has a lead
    assert out["gains"]["ff_lead"]["unit"] == "cycles"
    assert out["current_loop"]["lead_applied"] is True
    assert out["gains"]["kfff"]["unit"] == "current counts"
    assert out["gains"]["kc"]["value"] == pytest.approx(2000 * p["Ma_nm"])
    assert {"r2", "rms_nm", "cond", "samples", "current"} <= set(out["fit"])
    assert out["fit"]["current"] == "measured"
    assert out["fit"]["jerk_term_nm_per_rad_s3"] is None  # captured at the loop rate


def test_identify_without_profile_uses_flags_and_omits_gains(trace_file):
    r = run("identify", trace_file, "--kt-nm-per-a", 1.0, "--cutoff-hz", 60, "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    assert out["gains"] == {}
    assert out["parameters"]["J_kgm2"] == pytest.approx(2 * PAPER["j"], rel=0.01)
    assert out["fit"]["cutoff_hz"] == 60


def test_identify_tables(trace_file):
    r = run("identify", trace_file, "--profile", PROFILE)
    assert r.exit_code == 0, r.output
    assert "Identified mechanics" in r.output and "Kaff" not in r.output
    assert "kaff" in r.output and "condition number" in r.output


def _one_line_error(r, *words):
    assert r.exit_code == 1, r.output
    err = r.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in r.output + r.stderr
    for w in words:
        assert w in err, err


def test_error_paths(tmp_path, trace_file):
    _one_line_error(run("identify", tmp_path / "none.csv", "--kt-nm-per-a", 1), "cannot read")
    bad = tmp_path / "bad.toml"
    bad.write_text("[drive]\nname='x'\n")
    _one_line_error(run("identify", trace_file, "--profile", bad), "bad.toml", "missing")
    t = np.arange(2000) / FS
    flat = write_trace(
        tmp_path / "flat.csv",
        make_trace(
            {"t_s": t, "velocity_rad_s": np.full(t.size, 50.0), "current_a": np.ones(t.size)}
        ),
    )
    _one_line_error(run("identify", flat, "--kt-nm-per-a", 0.5), "no reversal")
    nan = tmp_path / "nan.csv"
    nan.write_text(
        "t_s,velocity_rad_s,current_a\n"
        + "".join(f"{k / FS},{'nan' if k == 5 else 1.0},1.0\n" for k in range(500))
    )
    _one_line_error(
        run("identify", nan, "--kt-nm-per-a", 0.5), f"{nan}: line 7: velocity_rad_s = nan"
    )


def test_usage_error_without_kt(trace_file, tmp_path):
    tr = make_trace(
        {"t_s": np.arange(300) / FS, "velocity_rad_s": np.ones(300), "current_a": np.ones(300)}
    )
    f = write_trace(tmp_path / "nokt.csv", tr)
    r = run("identify", f)
    assert r.exit_code == 2 and "kt-nm-per-a" in r.output + r.stderr


def test_debug_shows_traceback(tmp_path):
    r = run("--debug", "identify", tmp_path / "none.csv", "--kt-nm-per-a", 1)
    assert r.exit_code != 0 and r.exception is not None


def test_python_m_subprocess(trace_file):
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "canfftune",
            "identify",
            str(trace_file),
            "--profile",
            PROFILE,
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["fit"]["samples"] > 5000
    p = subprocess.run(
        [sys.executable, "-m", "canfftune", "identify", "missing.csv", "--kt-nm-per-a", "1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 1 and len(p.stderr.strip().splitlines()) == 1
    assert "Traceback" not in p.stderr
