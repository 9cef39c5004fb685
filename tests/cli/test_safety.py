"""Safe before it moves, through the real CLI against the simulated drive: the probe move runs
first, and a test program or validation move that would draw more than ``[limits] current_a``
is scaled to fit, or the run is refused, before the main motion (issue 14).

The runs use fast copies of the shipped profiles (1 kHz, a quarter of the distances: the same
axis and limits, a quarter of the simulated time) so the suite stays short."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from canfftune.cli import main
from canfftune.traces.trace import read_trace

ROOT = Path(__file__).resolve().parents[2]


def fast_copy(tmp_path: Path, name: str, current_a: float | None = None) -> Path:
    """``profiles/NAME.toml`` at 1 kHz with a quarter of each distance (and another current
    limit), written into ``tmp_path``."""
    text = (ROOT / "profiles" / f"{name}.toml").read_text()
    text = re.sub(r"(?m)^fs_hz = 2500\.0", "fs_hz = 1000.0", text)
    text = re.sub(r"(?m)^velocity_delay_s = .*$", "velocity_delay_s = 0.0005", text)
    text = re.sub(
        r"(?m)^distance_rev = ([0-9.]+)",
        lambda m: f"distance_rev = {float(m.group(1)) / 4}",
        text,
    )
    if current_a is not None:
        text = re.sub(r"(?m)^current_a = .*$", f"current_a = {current_a}", text)
    path = tmp_path / f"{name}-fast.toml"
    path.write_text(text)
    return path


def tune(profile: Path, out: Path, *args: str):
    return CliRunner().invoke(
        main, ["tune", "--sim", "--profile", str(profile), "--out", str(out), *args]
    )


def traces(out: Path) -> dict[str, Path]:
    return {p.stem: p for p in out.rglob("*.csv")}


def peak_measured_a(path: Path) -> float:
    """The peak |current| of a trace [A] (0 for one without currents: the validations)."""
    tr = read_trace(path)
    cols = [c for c in (tr.get("current_a"), tr.get("current_cmd_a")) if c is not None]
    return max((float(np.max(np.abs(c))) for c in cols), default=0.0)


def test_paper_axis_at_half_an_ampere_is_refused_at_enable(tmp_path):
    prof = fast_copy(tmp_path, "paper-axis", current_a=0.5)
    r = tune(prof, tmp_path / "out")
    assert r.exit_code == 1
    line = next(ln for ln in r.stderr.splitlines() if ln.startswith("error:"))
    assert re.match(r"error: probe failed: the axis needs [0-9.]+ A to hold at standstill", line)
    assert "current_a 0.5 A" in line and "old gains restored" in line
    assert set(traces(tmp_path / "out")) == {"hold"}  # nothing moved: the hold is kept


def test_paper_axis_at_8_amperes_is_scaled_and_no_sample_exceeds_it(tmp_path):
    prof = fast_copy(tmp_path, "paper-axis", current_a=8.0)
    r = tune(prof, tmp_path / "out", "--json")
    assert r.exit_code == 0, r.output + r.stderr
    assert "validation move scaled to" in r.stderr or "test program scaled to" in r.stderr
    files = traces(tmp_path / "out")
    assert {"hold", "probe", "trace", "validation_before", "validation_after"} <= set(files)
    for name, path in files.items():
        assert peak_measured_a(path) <= 8.0, name
    doc = json.loads(r.stdout)
    assert doc["parameters"]["J_kgm2"] == pytest.approx(0.001, rel=0.02)


def test_heavy_axis_program_is_scaled_within_25_amperes(tmp_path):
    r = tune(fast_copy(tmp_path, "heavy-axis"), tmp_path / "out", "--json")
    assert r.exit_code == 0, r.output + r.stderr
    assert "test program scaled to" in r.stderr, r.stderr
    for name, path in traces(tmp_path / "out").items():
        assert peak_measured_a(path) <= 25.0, name
    doc = json.loads(r.stdout)
    assert doc["parameters"]["J_kgm2"] == pytest.approx(0.004, rel=0.02)


def test_dry_run_says_the_current_is_unchecked_and_moves_nothing(tmp_path):
    r = tune(fast_copy(tmp_path, "heavy-axis"), tmp_path / "out", "--dry-run")
    assert r.exit_code == 0, r.output + r.stderr
    assert "the current could not be checked without moving" in r.stderr
    assert traces(tmp_path / "out") == {}


def test_dry_run_with_the_probe_runs_the_probe_only_and_writes_everything_back(tmp_path):
    r = tune(fast_copy(tmp_path, "heavy-axis"), tmp_path / "out", "--dry-run", "--probe")
    assert r.exit_code == 0, r.output + r.stderr
    assert "probe move:" in r.stderr and "test program scaled to" in r.stderr
    assert set(traces(tmp_path / "out")) == {"hold", "probe"}
    assert "dry run: only the probe moved, gains and settings written back" in r.stdout


def test_probe_needs_the_dry_run(tmp_path):
    r = tune(fast_copy(tmp_path, "paper-axis"), tmp_path / "out", "--probe")
    assert r.exit_code == 2 and "--probe runs the probe move only" in r.output + r.stderr


@pytest.mark.parametrize("name", ["cia402-csp"])
def test_csp_path_refuses_half_an_ampere_before_the_probe(tmp_path, name):
    prof = tmp_path / f"{name}.toml"
    text = (ROOT / "profiles" / f"{name}.toml").read_text()
    prof.write_text(re.sub(r"(?m)^current_a = .*$", "current_a = 0.5", text))
    r = tune(prof, tmp_path / "out")
    assert r.exit_code == 1
    assert "A to hold at standstill" in r.stderr, r.stderr
    assert set(traces(tmp_path / "out")) == {"hold"}


def test_a_drive_window_of_2000_counts_fits_the_program_before_it_moves(tmp_path):
    """The drive's own following-error window (0x6065) is smaller than the error without
    feedforward: the programs are scaled to fit it (or the run refused) before the main
    motion, and no sample of any recording comes near it."""
    prof = fast_copy(tmp_path, "paper-axis")
    prof.write_text(
        re.sub(
            r"(?m)^following_error_counts = .*$", "following_error_counts = 2000", prof.read_text()
        )
    )
    r = tune(prof, tmp_path / "out", "--json")
    assert "0x8611" not in r.stderr, r.stderr  # never a fault mid-program
    # planned and watched within 90 % of the drive's window (the tool stops first), which the
    # drive keeps for the run
    assert re.search(r"\(limit 1\.13\d* rad\)", r.stderr), r.stderr
    assert "following_error_window 2000 (was 2000)" in r.stderr, r.stderr
    files = traces(tmp_path / "out")
    if r.exit_code == 0:
        assert "scaled to" in r.stderr, r.stderr
    else:
        assert "does not fit the axis" in r.stderr and "trace" not in files, r.stderr
    for name, path in files.items():
        tr = read_trace(path)
        demand, actual = tr.get("position_demand_rad"), tr.get("position_rad")
        if demand is not None and actual is not None:
            err_counts = np.max(np.abs(demand - actual)) * 10000 / (2 * np.pi)
            assert err_counts < 0.9 * 2000, name


def test_a_small_following_error_limit_scales_the_program_and_holds(tmp_path):
    prof = fast_copy(tmp_path, "paper-axis")
    prof.write_text(
        re.sub(r"(?m)^following_error_rad = .*$", "following_error_rad = 2.0", prof.read_text())
    )
    r = tune(prof, tmp_path / "out", "--json")
    assert r.exit_code == 0, r.output + r.stderr
    assert "test program scaled to" in r.stderr, r.stderr
    tr = read_trace(traces(tmp_path / "out")["trace"])
    err = tr.get("position_demand_rad") - tr.get("position_rad")
    assert float(np.max(np.abs(err))) <= 2.0
