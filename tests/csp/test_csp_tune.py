"""Acceptance: the paper axis tuned through CSP against the free-running simulated standard
drive with the measured host timing (SYNC jitter, late setpoints, stalls), through the real
command line and run after run."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import pytest
from click.testing import CliRunner

from canfftune.cli import main
from canfftune.errors import TuneFailed
from canfftune.workflow.backup import read_backup
from canfftune.workflow.run import Run, TuneOptions
from tests.helpers import run_dir, sim_truth

from .harness import CSP_PROFILE, OFFSETS_PROFILE, STANDARD_PROFILE, Quiet, bench, profile

#: until the gains are refined from the measured tracking error (the capture biases J by a few
#: per cent at 500 Hz), J is identified within this; the others tightly
TOL = {"J_kgm2": 0.04, "B_nms_per_rad": 0.01, "Mf_nm": 0.02, "Ma_nm": 0.01}


def _tune(tmp_path: Path, profile_path: Path, *args: str) -> tuple[dict, str]:
    r = CliRunner().invoke(
        main,
        ["tune", "--sim", "--profile", str(profile_path), "--out", str(tmp_path), "--json", *args],
    )
    assert r.exit_code == 0, r.output + r.stderr
    return json.loads(r.stdout), r.stderr


@pytest.mark.parametrize("path", [STANDARD_PROFILE, CSP_PROFILE], ids=["cia402", "drive-gains"])
def test_a_standard_drive_through_the_command_line(tmp_path, path):
    doc, stderr = _tune(tmp_path, path)
    for k, v in sim_truth(path).items():
        assert doc["parameters"][k] == pytest.approx(v, rel=TOL[k]), k
    assert doc["tracking"]["ratio"] >= 20, doc["tracking"]
    assert doc["fit"]["fs_hz"] == 500.0
    assert doc["bus_budget"]["load"] < 0.3 and doc["bus_budget"]["fits"]
    streams = doc["stream"]
    labels = [s["label"] for s in streams]
    assert labels[:5] == [
        "holding current",
        "probe move",
        "test program",
        "validation move (no FF)",
        "validation move (with FF)",
    ]
    # refinement iterations only where the measured error said they pay (at most three)
    refined = labels[5:]
    assert refined == [f"validation move (refined {k})" for k in range(1, len(refined) + 1)]
    assert len(refined) == doc["validation"]["refine"]["iterations"] <= 3
    assert all(s["own_frames"] and s["sync_jitter_max_s"] < 1e-3 for s in streams)
    assert all(s["tracking_source"].startswith("0x60F4") for s in streams)
    assert "bus budget:" in stderr and "restoring the" in stderr
    backup = read_backup(run_dir(tmp_path) / "backup.json")
    names = {s.name for s in backup.settings}
    assert {"rpdo1.cob_id", "tpdo1.entry1", "sync_cob_id", "modes_of_operation"} <= names
    assert {"max_current", "following_error_window", "position_limit_min"} <= names  # guards


def test_runs_in_a_row_at_500_hz_keep_gains_or_stop_before_keeping_any():
    """Five seeds of the measured host timing (``bench/csp_runs.py`` runs ten and more)."""
    kept, stopped = 0, []
    for seed in range(5):
        with bench(profile(STANDARD_PROFILE), timing="measured", seed=seed) as b:
            with tempfile.TemporaryDirectory() as out:
                run = Run(b.drive, TuneOptions(out_dir=Path(out), clock=b.clock), Quiet())
                try:
                    res = run.execute()
                except TuneFailed as err:
                    stopped.append(str(err))
                    assert err.gains_restored is not False, str(err)
                    continue
        kept += 1
        assert res.tracking is not None and res.tracking.ratio >= 10
    assert kept >= 4, stopped


def test_250_hz_keeps_only_gains_that_hold_their_prediction():
    """At 250 Hz the capture biases J (interpolation ripple aliased to a constant): the run
    either keeps gains that reached their share of the predicted improvement, or refuses them
    with the old gains restored and the drive disabled; the filter follows the slower capture."""
    ui = Quiet()
    with bench(profile(STANDARD_PROFILE, cycle_hz=250.0), timing="measured", seed=1) as b:
        with tempfile.TemporaryDirectory() as out:
            run = Run(b.drive, TuneOptions(out_dir=Path(out), clock=b.clock), ui)
            try:
                res = run.execute()
            except TuneFailed as err:
                assert err.gains_restored is True, str(err)
                assert "prediction" in str(err) or "not trusted" in str(err), str(err)
                assert b.sim.state.name in ("READY_TO_SWITCH_ON", "SWITCH_ON_DISABLED")
                res = None
    assert any("filter cutoff 83.33 Hz instead of 88 Hz" in s for s in ui.steps), ui.steps
    if res is not None:
        assert res.proof is not None and res.proof.passed
        assert res.outcome is not None and res.outcome.ident.fs_hz == 250.0


def test_torque_offsets_at_500_hz(tmp_path):
    """A drive without gain objects: the gains stay in the tool and go out as 0x60B2."""
    with bench(profile(OFFSETS_PROFILE)) as b:
        ui = Quiet()
        res = Run(b.drive, TuneOptions(out_dir=tmp_path, clock=b.clock), ui).execute()
        assert b.sim.gains()["kc"] == 0.0  # the drive's own gains untouched
    assert res.outcome is not None and res.tracking is not None
    for k, v in sim_truth(OFFSETS_PROFILE).items():
        assert res.outcome.ident.values()[k] == pytest.approx(v, rel=TOL[k]), k
    assert res.outcome.ident.fs_hz == 500.0
    assert res.tracking.ratio >= 30
    assert res.backup == {}  # nothing in the drive to back up
    # hold, probe, test, validation without and with feedforward, refined ones (at most 3)
    streams = [s for s in ui.steps if "streaming" in s]
    assert res.proof is not None
    tries = len(res.proof.trials)
    assert ["with torque offsets" in s for s in streams] == [False] * 4 + [True] * tries
    assert 2 <= tries <= 4  # the identified J is a few per cent low: the tracking error says so
    j_used = res.proof.used.params[0]
    assert j_used == pytest.approx(sim_truth(OFFSETS_PROFILE)["J_kgm2"], rel=0.01)
