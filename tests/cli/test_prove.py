"""Gains proven on the axis, through the real command line on the simulated drive (table
path): bad gains are refined to within the targets, a validation that misses the share of its
prediction is refused with one line, traces with misattributed or made-up samples are refused
by ``identify``."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import canfftune.workflow.run as run_module
from canfftune.cli import main
from canfftune.config.profile import load_profile
from canfftune.identify.fit import Estimate
from canfftune.traces.trace import make_trace, read_trace, write_trace
from canfftune.workflow.analysis import gains_of
from canfftune.workflow.checks import plan_programs
from tests.helpers import sim_truth

PROFILE = "profiles/paper-axis.toml"
TRUTH = sim_truth(PROFILE)


def _error_line(stderr: str) -> str:
    assert "Traceback" not in stderr
    lines = [ln for ln in stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, stderr
    return lines[0]


def _bias(monkeypatch: pytest.MonkeyPatch, scale: tuple[float, float, float, float]) -> None:
    """The identification of the tune run, off by ``scale`` (as a capture's bias would leave
    it): the gains written first are the biased ones."""
    real = run_module.identify_trace

    def biased(*args, **kwargs):
        out = real(*args, **kwargs)
        ests = [
            Estimate(e.value * s, e.stderr) for e, s in zip(out.ident.estimates, scale, strict=True)
        ]
        ident = dataclasses.replace(
            out.ident, j_kgm2=ests[0], b_nms_per_rad=ests[1], mf_nm=ests[2], ma_nm=ests[3]
        )
        values = tuple(e.value for e in ests)
        gains = gains_of(values, args[3], out.current_loop, out.lead_applied)
        return dataclasses.replace(out, ident=ident, gains=gains)

    monkeypatch.setattr(run_module, "identify_trace", biased)


def _tune(out: Path, *args: str):
    return CliRunner().invoke(
        main, ["tune", "--sim", "--profile", PROFILE, "--out", str(out), "--json", *args]
    )


@pytest.fixture(scope="module")
def refined(tmp_path_factory):
    """A run whose identification is J*0.9: the refinement must find the inertia."""
    mp = pytest.MonkeyPatch()
    _bias(mp, (0.9, 1.0, 1.0, 1.0))
    try:
        r = _tune(tmp_path_factory.mktemp("refined"))
    finally:
        mp.undo()
    assert r.exit_code == 0, r.stderr
    return json.loads(r.stdout)


def test_bad_gains_are_refined_to_within_the_target(refined):
    v = refined["validation"]
    assert v["used"] == "refined" and v["passed"] is True
    assert 1 <= v["refine"]["iterations"] <= 3
    used = v["parameters"]
    for name in ("J_kgm2", "B_nms_per_rad", "Mf_nm", "Ma_nm"):
        assert used[name]["used"] == pytest.approx(TRUTH[name], rel=5e-4), name
    first, kept = v["trials"][0], v["trials"][v["kept_trial"]]
    assert first["parameters"]["J_kgm2"] == pytest.approx(0.9 * TRUTH["J_kgm2"], rel=1e-3)
    assert kept["peak_counts"] < first["peak_counts"] / 50
    # the tracking error's own estimate of J and B: its interval (or 1e-4, the noise-free
    # sim's model error) holds the truth
    for name in ("J_kgm2", "B_nms_per_rad"):
        lo, hi = used[name]["refined_ci95"]
        slack = 1e-4 * TRUTH[name]
        assert used[name]["fitted"] and lo - slack <= TRUTH[name] <= hi + slack
    assert not used["Mf_nm"]["fitted"] and used["Mf_nm"]["refined"] is None
    # the gains in the drive are the kept trial's
    assert refined["written"] == kept["gains"]


def test_json_has_the_checks_and_the_validation(refined):
    assert refined["trusted"] is True
    names = {c["name"] for c in refined["checks"]}
    assert {"j_phases", "j_segments", "acceleration", "residual", "loop_response"} <= names
    for c in refined["checks"]:
        assert {"name", "value", "limit", "passed"} <= set(c) and c["passed"], c
    v = refined["validation"]
    assert v["predicted_ratio"] > 0 and v["share"] >= v["min_share"]
    assert v["refine"]["stopped"]


def test_a_validation_missing_its_prediction_is_refused(tmp_path, monkeypatch):
    _bias(monkeypatch, (0.9, 1.0, 1.0, 1.0))
    r = _tune(tmp_path, "--refine", "0")
    assert r.exit_code == 1
    line = _error_line(r.stderr)
    assert "validate failed: the validation cut the peak tracking error" in line
    assert "share" in line and "< 0.5" in line and "old gains restored" in line
    doc = json.loads(r.stdout)
    assert doc["error"]["step"] == "validate" and doc["error"]["gains_restored"] is True


def test_an_untrusted_identification_is_refused_before_any_validation(tmp_path, monkeypatch):
    real = run_module.identify_trace

    def swapped(trace, *args, **kwargs):
        return real(_swap(trace, _fast_sample()), *args, **kwargs)

    monkeypatch.setattr(run_module, "identify_trace", swapped)
    r = _tune(tmp_path)
    assert r.exit_code == 1
    line = _error_line(r.stderr)
    assert "identify failed: the identification is not trusted: acceleration" in line
    assert "old gains restored" in line
    assert not list(tmp_path.glob("*/validation_before.csv"))


# --- identify on traces with injected faults ------------------------------------------------
def _fast_sample() -> int:
    """The sample of the test program where speed times acceleration is largest."""
    ident, _ = plan_programs(load_profile(PROFILE))
    return int(np.argmax(np.abs(ident.acceleration_rad_s2 * ident.velocity_rad_s)))


def _swap(trace, k: int):
    """Two neighbouring samples exchanged in every column (two TPDOs swapped)."""
    cols = {n: v.copy() for n, v in trace.columns.items()}
    for n, v in cols.items():
        if n != "t_s":
            v[k], v[k + 1] = v[k + 1], v[k]
    return make_trace(cols, trace.metadata)


def _interpolated(trace, k: int, n: int = 25):
    """``n`` samples from ``k`` on made up by linear interpolation in every column."""
    cols = {c: v.copy() for c, v in trace.columns.items()}
    for c, v in cols.items():
        if c != "t_s":
            v[k : k + n] = np.linspace(v[k - 1], v[k + n], n + 2)[1:-1]
    return make_trace(cols, trace.metadata)


@pytest.fixture(scope="module")
def trace_file(refined):
    return Path(refined["files"]["trace"])


def _identify(path, *args):
    return CliRunner().invoke(main, ["identify", str(path), "--profile", PROFILE, *args])


def test_the_clean_trace_is_trusted(trace_file):
    r = _identify(trace_file, "--json")
    assert r.exit_code == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["trusted"] is True and doc["fit"]["velocity"] == "position"


@pytest.mark.parametrize("fault", ["swap", "interpolated"])
def test_a_trace_with_misattributed_or_made_up_samples_is_refused(trace_file, tmp_path, fault):
    tr = read_trace(trace_file)
    k = _fast_sample()
    bad = _swap(tr, k) if fault == "swap" else _interpolated(tr, k)
    path = write_trace(tmp_path / "bad.csv", bad)
    r = _identify(path, "--json")
    assert r.exit_code == 1
    line = _error_line(r.stderr)
    assert json.loads(r.stdout) == {"error": {"cause": line[len("error: ") :], "exit_code": 1}}
    assert "the identification is not trusted:" in line and "--untrusted-ok" in line
    failed = "acceleration" if fault == "swap" else "residual"
    assert failed in line
    r = _identify(path, "--json", "--untrusted-ok")
    assert r.exit_code == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["trusted"] is False
    assert {c["name"] for c in doc["checks"] if not c["passed"]} >= {failed}
    r = _identify(path, "--untrusted-ok")
    assert r.exit_code == 0 and "FAIL" in r.stdout and "warning:" in r.stderr
