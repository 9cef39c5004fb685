"""What the tool says when the probe move cannot be used, and what it predicts from it."""

from __future__ import annotations

import numpy as np
import pytest

from canfftune.config.profile import load_profile
from canfftune.identify.fit import Estimate, Identification
from canfftune.identify.loop import LoopResponse
from canfftune.identify.trust import MAX_INVALID_SHARE
from canfftune.planning.probe import plan_probe
from canfftune.planning.scurve import MoveLimits
from canfftune.workflow.checks import plan_programs
from canfftune.workflow.probe import (
    CSP_ERROR_MARGIN,
    MAX_MODEL_OVER_SCALED,
    ProbeResult,
    held_error_rad,
    predicted_error_rad,
    predictor,
    spoilt_probe,
)


def test_a_recording_the_host_spoilt_is_named_as_such() -> None:
    valid = np.ones(1000)
    valid[100:160] = 0.0  # 6 % invalid
    err = spoilt_probe(valid)
    assert err is not None
    msg = str(err)
    assert "6.0 % of its samples are invalid" in msg and "cycle_hz" in msg


def test_a_few_invalid_samples_or_none_leave_it_usable() -> None:
    valid = np.ones(1000)
    valid[: int(MAX_INVALID_SHARE * 1000)] = 0.0  # at the limit
    assert spoilt_probe(valid) is None
    assert spoilt_probe(None) is None
    valid[int(MAX_INVALID_SHARE * 1000)] = 0.0  # one more
    assert spoilt_probe(valid) is not None


def _probe(loop, peak_error_rad=1.4):
    prof = load_profile("profiles/cia402-csp.toml")
    lim = prof.limits
    traj = plan_probe(
        lim.travel_rad,
        MoveLimits(lim.velocity_rad_s, lim.acceleration_rad_s2, lim.jerk_rad_s3),
        prof.scaling.fs_hz,
        500.0,
        lim.following_error_rad,
    ).traj
    est = [Estimate(v, 0.0) for v in (0.001, 0.02, 0.5, 1.0)]
    ident = Identification(*est, 1.0, 0.0, 4.0, 400, 0, "measured", 88.0, 500.0)
    return prof, ProbeResult(ident, 8.0, peak_error_rad, traj, traj.duration_s, loop)


def test_a_loop_model_that_extrapolates_its_slow_end_gives_way_to_the_scaled_peak():
    """The probe's loop model predicts a move unless it gives more than
    MAX_MODEL_OVER_SCALED times the probe's peak scaled by torque: a model without integral
    action (50 rad per N·m at DC), fitted on a probe too short to show it, would put the test
    program's error at the constant torque's 50 rad."""
    wild = LoopResponse((0.05,), (1.0, -0.999), 0, 500.0, 0.999, 0.0)
    fine = LoopResponse((2e-4,), (1.0, -1.6, 0.64), 0, 500.0, 0.999, 0.0)  # DC 1.6e-3 rad/N·m
    prof, wild_probe = _probe(wild)
    program, _ = plan_programs(prof)
    scaled = predictor(_probe(None)[1], prof)(program).error_rad
    assert predictor(wild_probe, prof)(program).error_rad == pytest.approx(scaled)
    assert predicted_error_rad(wild, program, wild_probe.ident) > MAX_MODEL_OVER_SCALED * scaled
    _, fine_probe = _probe(fine)
    model = predicted_error_rad(fine, program, fine_probe.ident)
    got = predictor(fine_probe, prof)(program).error_rad
    assert model < scaled and got == pytest.approx(
        max(model, held_error_rad(prof, fine_probe.ident, prof.limits.current_a, 200.0))
        * (1 + CSP_ERROR_MARGIN)
    )
