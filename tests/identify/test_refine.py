"""Loop response, prediction and refinement against the simulated closed loop (paper axis,
table mode: the drive's own central differences of the table, its lead, its current loop)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from canfftune.errors import IdentificationError
from canfftune.identify.current_loop import CurrentLoop, applied_current, ripple_offset_s
from canfftune.identify.loop import (
    LoopResponse,
    fit_loop_response,
    long_runs,
    loop_residual,
    needed_torque,
    restart_columns,
)
from canfftune.identify.refine import (
    FeedforwardBasis,
    correction,
    moving_rows,
    predict_error,
)
from canfftune.motion.path import demand_basis
from canfftune.planning.program import Segment, build_program
from canfftune.planning.scurve import MoveLimits
from canfftune.planning.trajectory import concatenate, hold
from canfftune_sim.axis import SimAxis
from canfftune_sim.config import sim_config_from_dict

CFG = sim_config_from_dict({"sim": {}})  # the paper's axis (every key at its default)
FS = CFG.fs_hz
CPR = CFG.position_counts_per_rev / (2 * math.pi)
TRUE = np.array([CFG.j_kgm2, CFG.b_nms_per_rad, CFG.mf_nm, CFG.ma_nm])
LOOP = CurrentLoop(CFG.current_loop_tau_s, 0.0, 0, 0.0, FS, "identified")
LEAD = LOOP.lead_s
VAL = concatenate(
    [
        hold(FS, 0.5),
        build_program(
            [Segment(60 * 2 * math.pi, MoveLimits(200.0, 1000.0, 100000.0 / 3))], FS, 0.05, 0.1
        ),
    ]
)
TABLE = np.rint(VAL.position_rad * CPR * CFG.program_lsb_per_count).astype(np.int32)


def _basis(lead_s: float = LEAD) -> FeedforwardBasis:
    """What the table path computes: central differences of the table as downloaded."""
    p = TABLE / CFG.program_lsb_per_count / CPR
    pad = np.concatenate([p[:1], p, p[-1:]])
    vel = 0.5 * (pad[2:] - pad[:-2]) * FS
    acc = (pad[2:] - 2 * pad[1:-1] + pad[:-2]) * FS * FS
    return demand_basis(acc, vel, FS, lead_s, LOOP)


BASIS = _basis()


def _run(params, lead_s: float = LEAD):
    """The validation move from a fresh enable with feedforward from ``params``: tracking error
    and actual position [rad], measured current [A]."""
    j, b, mf, ma = params
    kdt, kdp, kt = CFG.current_counts_per_a, CFG.position_counts_per_rev, CFG.kt_nm_per_a
    ax = SimAxis(CFG, seed=1)
    ax.kaff = 2 * math.pi * j * kdt * FS**2 / (kt * kdp)
    ax.kb = 2 * math.pi * b * kdt * FS / (kt * kdp)
    ax.kfff, ax.kc, ax.ff_lead_cycles = mf * kdt / kt, ma * kdt / kt, lead_s * FS
    ax.enabled = True
    ax.start_program(TABLE, 0b10011, TABLE.size)
    while ax.advance(5000):
        pass
    rec = ax.recording().astype(np.float64)
    return (rec[:, 0] - rec[:, 1]) / CPR, rec[:, 1] / CPR, rec[:, 2] / kdt


@pytest.fixture(scope="module")
def response() -> LoopResponse:
    e0, x0, i0 = _run((0.0, 0.0, 0.0, 0.0), 0.0)
    nom = BASIS.nominal
    torque = needed_torque(tuple(TRUE), nom[:, 0], nom[:, 1], x0, CFG.kt_nm_per_a * i0)
    return fit_loop_response(torque, e0, FS)


def _rows(x):
    return moving_rows(x, BASIS.moving(), 10)


def test_the_response_explains_the_error_without_feedforward(response):
    assert response.sim_r2 > 0.9999
    assert np.max(np.abs(np.roots(response.a))) < 1.0
    assert abs(response.dc_gain_rad_per_nm()) < 1e-2  # integral action: no steady error


def test_standstills_taken_from_the_motor_torque_make_the_loop_linear(response):
    """Where static friction holds the axis, Coulomb friction times the sign is not the torque
    the loop answered: with it the response explains far less."""
    e0, x0, _ = _run((0.0, 0.0, 0.0, 0.0), 0.0)
    nom = BASIS.nominal
    plain = fit_loop_response(needed_torque(tuple(TRUE), nom[:, 0], nom[:, 1], x0), e0, FS)
    assert 1 - plain.sim_r2 > 30 * (1 - response.sim_r2)


def test_the_prediction_matches_the_measured_error_of_exact_gains(response):
    e, _, _ = _run(TRUE)
    pred = predict_error(BASIS, tuple(TRUE), response)
    peak_m, peak_p = np.max(np.abs(e)) * CPR, np.max(np.abs(pred)) * CPR
    assert 0.5 < peak_p / peak_m < 1.5, (peak_p, peak_m)


def test_without_the_timing_model_the_prediction_misses():
    """A basis without the lead and the current loop predicts a far larger error."""
    plain = FeedforwardBasis(BASIS.nominal, BASIS.nominal, FS)
    assert np.allclose(plain.timing_residual_nm(tuple(TRUE)), 0.0)
    assert np.max(np.abs(BASIS.timing_residual_nm(tuple(TRUE)))) > 0.0


@pytest.mark.parametrize("scale", [(0.9, 1, 1, 1), (1.1, 0.95, 1, 1), (0.97, 1.03, 1, 1)])
def test_one_step_corrects_inertia_and_viscous_friction(response, scale):
    start = np.array(scale) * TRUE
    e, x, _ = _run(start)
    c = correction(e, BASIS, tuple(start), response, _rows(x))
    assert c.fitted == (True, True, False, False)  # friction steps: the loop's state absorbs them
    assert c.significant()
    new = start + np.array(c.step())
    np.testing.assert_allclose(new[:2], TRUE[:2], rtol=5e-4)
    assert c.expected_gain > 0.3


def test_exact_gains_need_no_correction(response):
    e, x, _ = _run(TRUE)
    c = correction(e, BASIS, tuple(TRUE), response, _rows(x))
    np.testing.assert_allclose(np.array(c.delta[:2]) / TRUE[:2], 0.0, atol=5e-5)
    assert c.expected_gain < 0.1


def test_the_ripple_offset_makes_the_sampled_current_the_mean_current():
    """A ramp command held over each cycle: through the first-order loop its mean current lags
    by tau + T/2, and that is what the re-timed samples show."""
    n = 400
    u = np.arange(n, dtype=np.float64)  # one unit per cycle
    i = applied_current(u, LOOP)
    lag_cycles = (LOOP.tau_s + 0.5 / FS) * FS
    np.testing.assert_allclose(i[200:-1] - (u[200:-1] - lag_cycles), 0.0, atol=1e-9)
    ideal = CurrentLoop(0.0, 0.0, 0, 0.0, FS, "profile")
    assert ripple_offset_s(ideal) == pytest.approx(0.5 / FS)
    assert ripple_offset_s(LOOP) == pytest.approx((1 / FS) ** 2 / (12 * LOOP.tau_s), rel=0.02)


def test_a_known_discrete_system_is_recovered():
    rng = np.random.default_rng(4)
    b, a = [0.0, 2e-3, -1.9e-3], [1.0, -1.7, 0.72]
    u = np.cumsum(rng.standard_normal(6000)) * 0.1
    y = signal.lfilter(b, a, u) + 1e-6 * rng.standard_normal(u.size)
    fit = fit_loop_response(u, y, 1000.0, na=2, nb=3, max_delay=1)
    assert fit.sim_r2 > 0.9999
    np.testing.assert_allclose(fit.apply(u), signal.lfilter(b, a, u), atol=5e-5)


def test_the_loops_state_after_a_glitch_left_out_is_fitted_free():
    """A glitch (an input the model never saw, here a pulse) leaves the loop ringing past the
    rows it disturbed: fitted through, no model explains it; with the rows left out and
    the state after the gap free, the system is recovered as without the glitch."""
    rng = np.random.default_rng(4)
    b, a = [0.0, 2e-3, -1.9e-3], [1.0, -1.7, 0.72]
    u = np.cumsum(rng.standard_normal(6000)) * 0.1
    seen = u.copy()
    for k in (1500, 3200, 4700):
        u[k : k + 5] += 80.0  # what the loop got, not what the model is given
    y = signal.lfilter(b, a, u) + 1e-6 * rng.standard_normal(u.size)
    rows = np.ones(u.size, dtype=bool)
    for k in (1500, 3200, 4700):
        rows[k : k + 30] = False
    rows[2000:2010] = False  # a short run between two gaps: too short to keep
    with pytest.raises(IdentificationError, match="not explained"):
        fit_loop_response(seen, y, 1000.0, na=2, nb=3, max_delay=1)
    fit = fit_loop_response(seen, y, 1000.0, na=2, nb=3, max_delay=1, rows=rows)
    assert fit.sim_r2 > 0.9999
    np.testing.assert_allclose(fit.apply(seen), signal.lfilter(b, a, seen), atol=5e-5)
    assert loop_residual(fit, seen, y, rows)[rows].std() < 1e-5


def test_restart_columns_stay_within_their_run():
    rows = np.zeros(40, dtype=bool)
    rows[0:10] = rows[15:25] = rows[30:32] = True
    cols = restart_columns(rows, np.array([1.0, -0.5]), after_gaps=True)
    assert len(cols) == 2  # runs after a gap, one column each (order 1); not the run from 0
    assert np.flatnonzero(cols[0]).tolist() == list(range(15, 25))
    assert np.flatnonzero(cols[1]).tolist() == [30, 31]
    assert long_runs(rows, 5).tolist() == (rows & (np.arange(40) < 25)).tolist()


def test_a_basis_taken_at_the_setpoints_the_drive_held():
    """After a late setpoint the drive held the last one a cycle and the move runs a cycle
    later: the rows follow the held setpoint; in order, the basis is itself."""
    n = 6
    nominal = np.column_stack([np.arange(n), np.arange(n) * 10.0, np.ones(n), np.ones(n)])
    basis = FeedforwardBasis(nominal, nominal * 2.0, 500.0)
    held = basis.latched(np.array([-1, 1, 1, 2, 3, 4, 5, 5]))
    assert held.nominal[:, 0].tolist() == [0, 1, 1, 2, 3, 4, 5, 5]
    assert held.applied[:, 1].tolist() == [0, 20, 20, 40, 60, 80, 100, 100]
    same = basis.latched(np.array([0, 1, 2, 3, 4, 5, 5]))
    assert same.nominal.shape == (7, 4) and same.nominal[:, 0].tolist() == [0, 1, 2, 3, 4, 5, 5]
    assert basis.latched(None) is basis


def test_bad_input_is_refused(response):
    with pytest.raises(IdentificationError, match="one length"):
        fit_loop_response(np.ones(10), np.ones(11), 1000.0)
    with pytest.raises(IdentificationError, match="no tracking error"):
        fit_loop_response(np.arange(500.0), np.zeros(500), 1000.0)
    with pytest.raises(IdentificationError, match="not explained"):
        rng = np.random.default_rng(0)
        fit_loop_response(rng.standard_normal(2000), rng.standard_normal(2000), 1000.0)
    with pytest.raises(IdentificationError, match="n x 4"):
        FeedforwardBasis(np.zeros((10, 3)), np.zeros((10, 3)), FS)
    e = np.zeros(TABLE.size)
    with pytest.raises(IdentificationError, match="same move"):
        correction(e[:-1], BASIS, tuple(TRUE), response, np.ones(e.size - 1, dtype=bool))
    with pytest.raises(IdentificationError, match="too few"):
        correction(e, BASIS, tuple(TRUE), response, np.zeros(e.size, dtype=bool))


def test_a_basis_resamples_to_a_recording_at_another_rate():
    half = BASIS.at(FS / 2, (BASIS.nominal.shape[0] + 1) // 2)
    assert half.fs_hz == FS / 2
    np.testing.assert_allclose(half.nominal[:, :2], BASIS.nominal[::2, :2], atol=1e-9)
    assert set(np.unique(half.nominal[:, 2])) <= {-1.0, 0.0, 1.0}
    assert BASIS.at(FS, BASIS.nominal.shape[0]) is BASIS


def test_a_run_of_rows_too_short_to_keep_does_not_make_the_system_singular(response):
    # a glitch leaves one sample in motion at the very end: its restart column is zero on
    # every row the prewhitening keeps (it was "singular matrix ... at diagonal 41")
    start = np.array((0.9, 1, 1, 1)) * TRUE
    e, x, _ = _run(start)
    rows = _rows(x)
    rows[-3:] = (False, False, True)
    c = correction(e, BASIS, tuple(start), response, rows)
    assert c.significant()
    np.testing.assert_allclose((start + np.array(c.step()))[:2], TRUE[:2], rtol=5e-4)


def test_a_free_timing_keeps_j_and_b_physical_when_the_basis_is_mistimed(response):
    """A basis that has the feedforward act a fraction of a cycle earlier than the drive does
    (here: a lead 0.4 cycles too long): with its timing fixed, J and B absorb the difference;
    left free, the timing is estimated and J, B come out as with the right basis."""
    start = np.array((0.95, 1.03, 1, 1)) * TRUE
    e, x, _ = _run(start)
    shift_s = 0.4 / FS
    wrong = _basis(LEAD + shift_s)
    free = FeedforwardBasis(wrong.nominal, wrong.applied, FS, free_timing=True)
    assert free.after(5).free_timing and free.at(FS / 2, 100).free_timing
    fixed = correction(e, wrong, tuple(start), response, _rows(x))
    c = correction(e, free, tuple(start), response, _rows(x))
    assert math.isnan(fixed.timing_s) and fixed.timing_step_s() == 0.0
    biased = abs((start[0] + fixed.delta[0]) / TRUE[0] - 1)
    assert biased > 2e-3
    np.testing.assert_allclose((start + np.array(c.step()))[:2], TRUE[:2], rtol=biased / 20)
    assert c.timing_s == pytest.approx(-shift_s, rel=0.05)
    assert c.timing_step_s() == c.timing_s
    # the estimate is the retiming that makes the basis the drive's again (acceleration and
    # velocity: the sign and the constant are steps, which interpolation blurs)
    back = free.retimed(c.timing_s).applied[:, :2]
    wrong_by = np.max(np.abs(wrong.applied[:, :2] - BASIS.applied[:, :2]), axis=0)
    assert np.all(np.max(np.abs(back - BASIS.applied[:, :2]), axis=0) < 0.15 * wrong_by)


def test_what_the_gains_left_is_measured_less_the_loops_free_answer_to_each_glitch(response):
    """After each glitch left out the loop rings on (here: the free response of a loop whose
    poles lie a little inside the model's, from a state ~100x the error exact gains leave;
    the real loop after a saturating glitch is not quite the model either): what the gains
    left is the measured error less that answer fitted as measured (the whitened fit drops
    each run's first rows and hardly sees a slow mode's level), also on a run only 30 rows
    long between two glitches."""
    e, x, _ = _run(TRUE)
    rows = _rows(x)
    clean = float(np.max(np.abs(e[rows])))
    order = len(response.a) - 1
    loop = np.real(np.poly(np.roots(response.a) * 0.99998))
    rng = np.random.default_rng(2)
    ring = np.zeros_like(e)
    moving = np.flatnonzero(rows)
    starts = [int(moving[0]) + k for k in (600, 1400, 1470, 2600)]
    for s in starts:
        rows[s - 40 : s] = False  # the glitch's samples, left out
        state = np.zeros(e.size)
        state[s : s + order] = rng.standard_normal(order)
        free = signal.lfilter([1.0], loop, state)
        ring[s:] = free[s:] / np.max(np.abs(free[s : s + 500])) * 100.0 * clean
    e = e + ring
    assert 30 <= starts[2] - starts[1] - 40 < 40  # the short run
    c = correction(e, BASIS, tuple(TRUE), response, rows)
    # with the whitened fit's free responses: ~19000x the clean peak
    assert c.peak_gains_rad < 0.1 * float(np.max(np.abs(ring))), c.peak_gains_rad / clean
    assert c.peak_expected_rad > 50.0 * clean  # the prediction carries the ringing


def test_a_demand_offset_the_error_carries_is_not_folded_into_j(response):
    """The drive's loop follows a motion beside the demand its error is sampled at (CSP: the
    chords' mean, a * T**2 / 12): the error then carries minus that offset whatever the gains.
    Unmodelled it biases J; in the basis it is subtracted and J, B come out as without it;
    the basis keeps it through its selections."""
    start = np.array((0.95, 1.03, 1, 1)) * TRUE
    e, x, _ = _run(start)
    offset = BASIS.nominal[:, 0] * (1 / 250.0) ** 2 / 12.0  # a 250 Hz CSP drive's chords
    carried = e - offset
    with_offset = FeedforwardBasis(
        BASIS.nominal, BASIS.applied, FS, BASIS.free_timing, demand_offset_rad=offset
    )
    rows = _rows(x)
    clean = correction(e, BASIS, tuple(start), response, rows)
    plain = correction(carried, BASIS, tuple(start), response, rows)
    modelled = correction(carried, with_offset, tuple(start), response, rows)
    j = [(start[0] + c.delta[0]) / TRUE[0] - 1 for c in (clean, plain, modelled)]
    assert abs(j[1] - j[0]) > 2e-3  # folded into J
    assert abs(j[2] - j[0]) < 1e-6
    np.testing.assert_allclose(modelled.delta, clean.delta, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(
        predict_error(with_offset, tuple(start), response),
        predict_error(BASIS, tuple(start), response) - offset,
    )
    held = np.r_[0, np.arange(BASIS.nominal.shape[0] - 1)]  # one late setpoint, then a cycle behind
    np.testing.assert_array_equal(with_offset.after(7).offset_rad(), offset[7:])
    np.testing.assert_array_equal(with_offset.latched(held).offset_rad(), offset[held])
    np.testing.assert_array_equal(with_offset.retimed(1e-4).offset_rad(), offset)
    assert with_offset.at(FS / 2, 100).offset_rad().shape == (100,)
    assert np.all(BASIS.offset_rad() == 0.0)
