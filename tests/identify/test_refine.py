"""Loop response and refinement against the simulated closed loop (paper axis, table mode)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from canfftune.errors import IdentificationError
from canfftune.identify.loop import LoopResponse, fit_loop_response
from canfftune.identify.refine import basis_signals, correction
from canfftune.planning.program import Segment, build_program
from canfftune.planning.scurve import MoveLimits
from canfftune.planning.trajectory import concatenate, hold
from canfftune_sim.axis import SimAxis
from canfftune_sim.config import sim_config_from_dict

CFG = sim_config_from_dict({"sim": {}})  # the paper's axis (every key at its default)
FS = CFG.fs_hz
CPR = CFG.position_counts_per_rev / (2 * math.pi)
TRUE = np.array([CFG.j_kgm2, CFG.b_nms_per_rad, CFG.mf_nm, CFG.ma_nm])
VAL = concatenate(
    [
        hold(FS, 0.5),
        build_program(
            [Segment(60 * 2 * math.pi, MoveLimits(200.0, 1000.0, 100000.0 / 3))], FS, 0.05, 0.1
        ),
    ]
)
ACC, VEL = VAL.acceleration_rad_s2, VAL.velocity_rad_s


def _run(params, lead_cycles=2.5):
    """The validation move from a fresh enable with feedforward from ``params``: the tracking
    error and the actual position [rad]."""
    j, b, mf, ma = params
    kdt, kdp, kt = CFG.current_counts_per_a, CFG.position_counts_per_rev, CFG.kt_nm_per_a
    ax = SimAxis(CFG, seed=1)
    ax.kaff = 2 * math.pi * j * kdt * FS**2 / (kt * kdp)
    ax.kb = 2 * math.pi * b * kdt * FS / (kt * kdp)
    ax.kfff, ax.kc, ax.ff_lead_cycles = mf * kdt / kt, ma * kdt / kt, lead_cycles
    ax.enabled = True
    table = np.rint(VAL.position_rad * CPR * CFG.program_lsb_per_count).astype(np.int32)
    ax.start_program(table, 0b11, table.size)
    while ax.advance(2000):
        pass
    rec = ax.recording().astype(np.float64)
    return (rec[:, 0] - rec[:, 1]) / CPR, rec[:, 1] / CPR


@pytest.fixture(scope="module")
def response() -> LoopResponse:
    e0, pos = _run((0.0, 0.0, 0.0, 0.0), 0.0)
    v_act = np.gradient(pos, 1 / FS)
    sign_act = np.where(np.abs(v_act) > 0.02, np.sign(v_act), 0.0)
    torque = TRUE[0] * ACC + TRUE[1] * VEL + TRUE[2] * sign_act + TRUE[3]
    return fit_loop_response(torque, e0, FS)


def test_the_response_explains_the_error_without_feedforward(response):
    assert response.sim_r2 > 0.99
    assert np.max(np.abs(np.roots(response.a))) < 1.0
    assert abs(response.dc_gain_rad_per_nm()) < 1e-2  # integral action: no steady error


@pytest.mark.parametrize("scale", [(0.97, 1, 1, 1), (0.67, 1, 1, 1), (1.0, 1.05, 0.95, 1.0)])
def test_one_refinement_step_cuts_the_parameter_error(response, scale):
    start = np.array(scale) * TRUE
    e1, _ = _run(start)
    c = correction(e1, basis_signals(ACC, VEL), response)
    assert c.fitted == (True, True, True, False)  # a constant is absorbed by the integrator
    new = start + np.array(c.delta)
    before = np.max(np.abs(start[:3] / TRUE[:3] - 1))
    after = np.max(np.abs(new[:3] / TRUE[:3] - 1))
    assert after <= 0.4 * before, (before, new[:3] / TRUE[:3] - 1)
    assert c.significant()


def test_refinement_converges_in_three_trials(response):
    params = np.array([0.67, 1.0, 1.0, 1.0]) * TRUE
    for _ in range(3):
        e, _ = _run(params)
        params = params + np.array(correction(e, basis_signals(ACC, VEL), response).delta)
    assert np.allclose(params[:3] / TRUE[:3], 1.0, atol=2e-3)


def test_exact_gains_need_no_correction(response):
    e, _ = _run(TRUE)
    c = correction(e, basis_signals(ACC, VEL), response)
    assert not c.significant()
    assert np.allclose(np.array(c.delta[:3]) / TRUE[:3], 0.0, atol=1e-3)


def test_a_known_discrete_system_is_recovered():
    rng = np.random.default_rng(4)
    b, a = [0.0, 2e-3, -1.9e-3], [1.0, -1.7, 0.72]
    u = np.cumsum(rng.standard_normal(6000)) * 0.1
    y = signal.lfilter(b, a, u) + 1e-6 * rng.standard_normal(u.size)
    fit = fit_loop_response(u, y, 1000.0, na=2, nb=3, max_delay=1)
    assert fit.sim_r2 > 0.9999
    np.testing.assert_allclose(fit.apply(u), signal.lfilter(b, a, u), atol=5e-5)


def test_bad_input_is_refused():
    with pytest.raises(IdentificationError, match="one length"):
        fit_loop_response(np.ones(10), np.ones(11), 1000.0)
    with pytest.raises(IdentificationError, match="no tracking error"):
        fit_loop_response(np.arange(500.0), np.zeros(500), 1000.0)
    with pytest.raises(IdentificationError, match="not explained"):
        rng = np.random.default_rng(0)
        fit_loop_response(rng.standard_normal(2000), rng.standard_normal(2000), 1000.0)
