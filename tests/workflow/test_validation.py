"""The prover's rules on trials built by hand: when refinement goes on or stops, which trial is
kept, and the one line of a refusal."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from canfftune.config.profile import load_profile
from canfftune.drive.recording import Recording
from canfftune.drive.units import DriveUnits
from canfftune.identify.current_loop import CurrentLoop
from canfftune.identify.fit import Estimate, FitData, Identification
from canfftune.identify.loop import LoopResponse
from canfftune.identify.refine import Correction
from canfftune.identify.trust import Check
from canfftune.motion.path import demand_basis
from canfftune.workflow.analysis import Outcome
from canfftune.workflow.refusal import refusal
from canfftune.workflow.validation import LoopModel, Prover, Trial

UNITS = DriveUnits.from_profile(load_profile("profiles/paper-axis.toml"))
P0 = (0.001, 0.02, 0.5, 1.0)


def _prover(refine: int | None = None, checks: tuple[Check, ...] = ()) -> Prover:
    n = 200
    vel = np.concatenate([np.zeros(50), np.full(100, 10.0), np.zeros(50)])
    basis = demand_basis(
        np.zeros(n), vel, UNITS.fs_hz, 0.0, CurrentLoop(0, 0, 0, 0, 2500, "profile")
    )
    loop = LoopModel(LoopResponse((1e-6,), (1.0, -0.5), 0, UNITS.fs_hz, 0.9999, 0.0), 1e-4, 1e-5)
    j, b, mf, ma = (Estimate(v, 0.01 * v) for v in P0)
    ident = Identification(j, b, mf, ma, 0.99, 0.01, 2.0, 1000, 10, "measured", 88.0, 2500.0)
    fit = FitData(np.zeros(1), np.zeros(1), np.zeros(1), np.ones(1, dtype=bool))
    return Prover(basis, loop, Outcome(ident, fit, None, checks=checks), UNITS, refine)


def _corr(delta_j: float, stderr_j: float, gain: float = 0.5) -> Correction:
    return Correction(
        (delta_j, 0.0, 0.0, 0.0),
        (stderr_j, 1.0, math.nan, math.nan),
        (True, True, False, False),
        0.9,
        1e-5,
        1e-4,
        2,
        1.0,
        1.0 - gain,
    )


def _trial(peak: float, corr: Correction | None, params=P0) -> Trial:
    return Trial(params, {"kaff": 1.0}, peak, peak / 3, 10.0, corr)


def test_a_significant_correction_that_pays_makes_the_next_parameters():
    p = _prover()
    p.trials.append(_trial(100.0, _corr(1e-4, 1e-6)))
    nxt = p.next_params()
    assert nxt is not None and nxt[0] == pytest.approx(P0[0] + 1e-4) and nxt[1:] == P0[1:]


@pytest.mark.parametrize(
    "corr,refine,why",
    [
        (_corr(1e-6, 1e-6), None, "no correction beyond 4 standard errors"),
        (_corr(2e-6, 1e-7, gain=0.05), None, "would cut the peak error by 5 %"),
        (_corr(1e-4, 1e-6), 0, "0 iteration(s) done (--refine 0)"),
    ],
)
def test_refinement_stops_and_says_why(corr, refine, why):
    p = _prover(refine)
    p.trials.append(_trial(100.0, corr))
    assert p.next_params() is None and why in p.stopped


def test_a_correction_beyond_half_is_scaled_to_half_in_its_direction():
    """J 33 % low needs +50 % (a capture slower than the loop): the trial goes half way in
    the correction's direction, the next iteration on from there."""
    p = _prover()
    c = _corr(6e-4, 1e-6)
    c = dataclasses.replace(c, delta=(6e-4, -0.004, 0.0, 0.0), stderr=(1e-6, 1e-4) + c.stderr[2:])
    p.trials.append(_trial(100.0, c))
    nxt = p.next_params()
    assert nxt is not None
    assert nxt[0] == pytest.approx(P0[0] * 1.5)
    assert nxt[1] == pytest.approx(P0[1] - 0.004 * 0.5e-3 / 6e-4)
    assert nxt[2:] == P0[2:]


J_PHASES = Check("j_phases", 3.2, 2.0, False, "%", proof=True)


def test_a_proof_standing_in_for_a_j_check_needs_j_proven_by_the_tracking_error():
    """An identification on proof keeps gains only where the kept trial's tracking error puts
    J within 1 % of what its gains used; else refused with the check and the figure."""
    p = _prover(checks=(J_PHASES,))
    p.trials.append(_trial(5.0, _corr(2e-5, 1e-7)))  # J 2 % off: the next trial corrects it
    p.trials.append(_trial(4.0, _corr(3e-6, 1e-7)))  # 0.3 %: proven
    proof = p.verdict(2000.0)
    assert proof.kept == 1 and proof.passed
    assert proof.j_off == pytest.approx(0.003 - 1.96e-4, rel=1e-4)  # less its 95 % interval
    assert proof.as_dict()["covers"][0]["name"] == "j_phases"
    p = _prover(checks=(J_PHASES,))
    p.trials.append(_trial(5.0, _corr(2e-5, 1e-7)))
    p.stopped = "1 iteration(s) done (--refine 1)"
    proof = p.verdict(2000.0)
    assert not proof.passed
    assert str(refusal(proof)) == (
        "the identification is not trusted (j_phases 3.2 % > 2 %) and the tracking error does "
        "not prove J: J of the kept gains is off by at least 2 % (at most 1 %; refinement: 1 "
        "iteration(s) "
        "done (--refine 1)); the old gains were restored"
    )


def test_a_capture_slower_than_the_loop_needs_j_proven_too():
    """At 2 loop cycles per sample the fit's J carries the loop's aliased ripple even where
    every check passed: the tracking error must prove it; at every cycle it need not."""
    slow = Check("capture_vs_loop", 2.0, 10.0, True, "cycles/sample")
    p = _prover(checks=(slow,))
    p.trials.append(_trial(5.0, _corr(1.6e-5, 1e-7)))
    proof = p.verdict(2000.0)
    assert not proof.passed and "the capture is slower than the drive's loop" in str(refusal(proof))
    p.trials.append(_trial(6.0, _corr(2e-6, 1e-7)))  # a peak 20 % higher, but J proven
    proof = p.verdict(2000.0)
    assert proof.kept == 1 and proof.passed
    p = _prover(checks=(dataclasses.replace(slow, value=1.0),))
    p.trials.append(_trial(5.0, _corr(1.6e-5, 1e-7)))
    proof = p.verdict(2000.0)
    assert proof.passed and proof.j_off is None


def test_j_off_by_half_a_percent_is_corrected_where_the_peak_does_not_show_it():
    """A move whose peak is the host's glitches' (or the timing's) would not show a J 0.6 %
    off: the correction goes on all the same, and a trial within 10 % of the best is kept
    over an earlier one."""
    p = _prover()
    p.trials.append(_trial(10.0, _corr(6e-6, 1e-7, gain=0.02)))
    nxt = p.next_params()
    assert nxt is not None and nxt[0] == pytest.approx(P0[0] + 6e-6)
    p.trials.append(_trial(10.5, _corr(1e-7, 1e-7)))
    assert p.next_params() is None and p.best() == 1


def test_an_explicit_refine_runs_what_the_prediction_doubts():
    p = _prover(2)
    p.trials.append(_trial(100.0, _corr(1e-4, 1e-6, gain=0.05)))
    assert p.next_params() is not None


def test_a_worse_iteration_stops_and_the_best_trial_is_kept():
    p = _prover()
    p.trials += [_trial(100.0, _corr(1e-4, 1e-6)), _trial(20.0, _corr(1e-5, 1e-7))]
    assert p.next_params() is not None  # 80 % better: go on
    p.trials.append(_trial(19.0, _corr(1e-6, 1e-8)))
    assert p.next_params() is None and "improved the peak by 5 %" in p.stopped
    proof = p.verdict(2000.0)
    assert proof.kept == 2 and proof.used.peak_counts == 19.0
    assert proof.measured_ratio == pytest.approx(2000 / 19)
    assert proof.predicted_ratio == pytest.approx(2000 / 10)
    assert proof.share == pytest.approx(10 / 19) and proof.passed


def test_a_trial_far_worse_than_predicted_is_refused_with_the_numbers():
    p = _prover(0)
    p.trials.append(_trial(90.59, None))
    proof = p.verdict(2655.3)
    assert not proof.passed
    assert str(refusal(proof)) == (
        "the validation cut the peak tracking error 29.3x (2655 -> 90.59 counts), the "
        "prediction 266x (10 counts): share 0.11 < 0.5; the old gains were restored"
    )
    p = _prover(0)
    p.trials.append(_trial(3000.0, None))
    assert "did not reduce the tracking error" in str(refusal(p.verdict(2655.3)))


def test_the_proof_reports_identified_refined_and_used_parameters():
    p = _prover()
    p.trials.append(_trial(5.0, _corr(2e-6, 1e-7)))
    doc = p.verdict(2000.0).as_dict()
    j = doc["parameters"]["J_kgm2"]
    assert j["identified"] == P0[0] and j["used"] == P0[0]
    assert j["refined"] == pytest.approx(P0[0] + 2e-6) and j["fitted"]
    assert doc["parameters"]["Mf_nm"]["refined"] is None
    assert doc["used"] == "identified" and doc["refine"]["iterations"] == 0


def test_trials_are_compared_by_what_the_gains_left_not_by_the_ringing_after_the_start():
    """The refined trial's move began later after enabling and rang more: its measured peak is
    no better, but the error its gains left is a fifth: it goes on and it is kept."""
    p = _prover()
    first = Trial(P0, {"kaff": 1.0}, 35.0, 12.0, 30.0, _corr(1e-4, 1e-6), 10.0, 25.0)
    second = Trial(P0, {"kaff": 1.0}, 36.0, 9.0, 36.0, _corr(1e-6, 1e-6), 12.0, 5.0)
    p.trials += [first, second]
    assert second.comparable_counts == 5.0 and _trial(7.0, None).comparable_counts == 7.0
    assert p.next_params() is None and "no correction beyond" in p.stopped  # not "improved"
    proof = p.verdict(2650.0)
    assert proof.kept == 1 and proof.passed
    assert proof.as_dict()["trials"][1]["gains_peak_counts"] == 5.0
    p.trials[1] = Trial(P0, {"kaff": 1.0}, 30.0, 9.0, 36.0, _corr(1e-6, 1e-6), 12.0, 24.0)
    assert p.next_params() is None and "improved the peak by 4 %" in p.stopped


def test_a_move_the_host_was_late_in_is_judged_on_what_the_gains_left():
    """Late setpoints while moving put the loop's answer to the host into the measured peak
    (1333 counts): the proof judges what the gains left (7.7) against the peak predicted from
    rest (13.3) and says so; without the glitch the measured peak is judged."""
    late = Trial(P0, {"kaff": 1.0}, 1333.0, 380.0, 1331.0, _corr(1e-6, 1e-6), 13.3, 7.7, True)
    p = _prover()
    p.trials.append(late)
    proof = p.verdict(2481.0)
    assert proof.passed and proof.measured_ratio == pytest.approx(2481 / 7.7)
    assert proof.predicted_ratio == pytest.approx(2481 / 13.3)
    assert proof.as_dict()["judged"] == "gains_left"
    clean = dataclasses.replace(late, glitched=False)
    p = _prover()
    p.trials.append(clean)
    proof = p.verdict(2481.0)
    assert proof.measured_ratio == pytest.approx(2481 / 1333) and proof.as_dict()["judged"] == (
        "measured"
    )
    p = _prover(0)
    p.trials.append(dataclasses.replace(late, gains_peak_counts=60.0))
    assert "(what the gains left around the host's glitches)" in str(refusal(p.verdict(2481.0)))


def test_a_loop_fitted_on_a_trace_whose_rate_is_rebuilt_from_its_time_column_still_refines():
    # a trace's rate comes back from its time column as 1 / ((t[-1] - t[0]) / (n - 1)), which
    # for some lengths misses the recording's rate in the last bit: the correction was skipped
    # and a proof that needed J refused ("recorded at another rate than the loop response")
    n = 2003
    rebuilt = 1.0 / ((np.arange(n) / 500.0)[-1] / (n - 1))
    assert rebuilt != 500.0
    vel = np.concatenate([np.zeros(100), np.full(n - 200, 10.0), np.zeros(100)])
    loop_cl = CurrentLoop(0, 0, 0, 0, 500.0, "profile")
    basis = demand_basis(np.zeros(n), vel, 500.0, 0.0, loop_cl)
    loop = LoopModel(LoopResponse((1e-6,), (1.0, -0.5), 0, rebuilt, 0.9999, 0.0), 1e-4, 1e-5)
    j, b, mf, ma = (Estimate(v, 0.01 * v) for v in P0)
    ident = Identification(j, b, mf, ma, 0.99, 0.01, 2.0, 1000, 10, "measured", 88.0, 500.0)
    fit = FitData(np.zeros(1), np.zeros(1), np.zeros(1), np.ones(1, dtype=bool))
    prover = Prover(basis, loop, Outcome(ident, fit, None), UNITS, None)
    x = np.cumsum(vel) / 500.0 * UNITS.counts_per_rad
    rng = np.random.default_rng(0)
    actual = x - rng.normal(0.0, 1.0, n)
    rec = Recording(500.0, {"position_demand": x, "position_actual": actual})
    trial = prover.add(rec, P0, {"kaff": 1.0})
    assert trial.correction is not None


def test_a_j_the_tracking_error_could_not_estimate_is_said_so_in_one_line():
    p = _prover(checks=(J_PHASES,))
    p.trials.append(_trial(5.0, None))  # no correction: J not estimated
    p.stopped = "the validation is recorded at another rate than the loop response"
    proof = p.verdict(2000.0)
    assert not proof.passed and math.isinf(proof.j_off)
    assert "J of the kept gains could not be estimated (at most 1 %" in str(refusal(proof))
