"""Acceptance: the paper axis tuned through the CSP path (drive gains, and torque offsets)."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

import canfftune_sim.node
from canfftune.cli import main
from canfftune.workflow.run import Run, TuneOptions
from canfftune_sim.csp import SimCspDrive
from tests.helpers import sim_truth

from .harness import CSP_PROFILE, OFFSETS_PROFILE, Quiet, bench, profile

TOL = {"J_kgm2": 0.01, "B_nms_per_rad": 0.01, "Mf_nm": 0.02, "Ma_nm": 0.01}


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    """`canfftune tune --sim --profile profiles/paper-axis-csp.toml --json`."""
    out = tmp_path_factory.mktemp("csp")
    mp = pytest.MonkeyPatch()
    # cli/options.py builds SimDrive; the CSP-capable one is a drop-in (until it builds that)
    mp.setattr(canfftune_sim.node, "SimDrive", SimCspDrive)
    try:
        r = CliRunner().invoke(
            main, ["tune", "--sim", "--profile", str(CSP_PROFILE), "--out", str(out), "--json"]
        )
    finally:
        mp.undo()
    assert r.exit_code == 0, r.output + r.stderr
    return json.loads(r.stdout), r.stderr


def test_paper_axis_through_csp(cli_run):
    doc, stderr = cli_run
    for k, v in sim_truth(CSP_PROFILE).items():
        assert doc["parameters"][k] == pytest.approx(v, rel=TOL[k]), k
    assert doc["tracking"]["ratio"] >= 30, doc["tracking"]
    assert doc["fit"]["fs_hz"] == 2500.0 and doc["fit"]["current"] == "measured"
    assert set(doc["written"]) == {"kaff", "kb", "kfff", "kc"}
    assert "streaming 14885 setpoints at 2500 Hz" in stderr
    assert "TPDO frames missed 0" in stderr


def test_torque_offsets_at_500_hz(tmp_path):
    """A drive without gain objects: the gains stay in the tool and go out as 0x60B2."""
    with bench(profile(OFFSETS_PROFILE)) as b:
        ui = Quiet()
        res = Run(b.drive, TuneOptions(out_dir=tmp_path), ui).execute()
        assert b.sim.torque_offset == 200  # Kc, at rest after the validation move
        assert b.sim.gains()["kc"] == 0.0  # the drive's own gains untouched
    assert res.outcome is not None and res.tracking is not None
    for k, v in sim_truth(OFFSETS_PROFILE).items():
        assert res.outcome.ident.values()[k] == pytest.approx(v, rel=TOL[k]), k
    assert res.outcome.ident.fs_hz == 500.0
    assert res.tracking.ratio >= 30
    assert res.written["kaff"] == pytest.approx(0.002, rel=0.01)  # J/Kt [A per rad/s²]
    assert res.backup == {}  # nothing in the drive to back up
    streams = [s for s in ui.steps if "streaming" in s]  # test program, validation twice
    assert ["with torque offsets" in s for s in streams] == [False, False, True]
