"""Tests of canfftune.planning: S-curve moves, trajectories and the identification program."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from canfftune.planning.program import Segment, build_program, check_within, peak_excursion_rad
from canfftune.planning.scurve import MoveLimits, SCurvePlan, plan_move
from canfftune.planning.trajectory import Trajectory, concatenate, hold, sample_move

TWO_PI = 2.0 * math.pi
FS_HZ = 2500.0
RTOL = 1e-9

# profiles/paper-axis.toml, [[program.segment]] and [program.validation]
PAPER_SEGMENTS = [
    (5.0, MoveLimits(50.0, 1000.0, 50000.0)),
    (15.0, MoveLimits(120.0, 2000.0, 100000.0)),
    (30.0, MoveLimits(200.0, 1000.0, 50000.0)),
]
PAPER_VALIDATION = (60.0, MoveLimits(200.0, 1000.0, 33333.333333333336))
PAPER_SAFETY = MoveLimits(250.0, 3000.0, 200000.0)
PAPER_TRAVEL_RAD = 400.0

# hypothesis: deterministic, no deadline (first calls import ruckig etc.)
PROPS = settings(derandomize=True, deadline=None, max_examples=150)


def _log_uniform(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(math.log10(lo), math.log10(hi)).map(lambda e: 10.0**e)


distances = st.tuples(_log_uniform(1e-3, 1e3), st.booleans()).map(
    lambda ds: -ds[0] if ds[1] else ds[0]
)
limits_st = st.builds(
    MoveLimits,
    velocity_rad_s=_log_uniform(1.0, 500.0),
    acceleration_rad_s2=_log_uniform(10.0, 1e5),
    jerk_rad_s3=_log_uniform(100.0, 1e7),
)


def _fs_for(plan: SCurvePlan) -> float:
    """2500 Hz, lowered for long moves to keep a sampled move under ~20 000 samples."""
    return min(FS_HZ, 20000.0 / max(plan.duration_s, 1e-9))


def _ruckig_duration(distance_rad: float, limits: MoveLimits) -> float:
    ruckig = pytest.importorskip("ruckig")
    otg = ruckig.Ruckig(1)
    inp = ruckig.InputParameter(1)
    inp.current_position = [0.0]
    inp.current_velocity = [0.0]
    inp.current_acceleration = [0.0]
    inp.target_position = [distance_rad]
    inp.target_velocity = [0.0]
    inp.target_acceleration = [0.0]
    inp.max_velocity = [limits.velocity_rad_s]
    inp.max_acceleration = [limits.acceleration_rad_s2]
    inp.max_jerk = [limits.jerk_rad_s3]
    traj = ruckig.Trajectory(1)
    try:
        result = otg.calculate(inp, traj)
    except ruckig.RuckigError:
        # ruckig 0.19.4 finds no profile for rare inputs, e.g. 4.175680988359961 rad at
        # (251.82, 27542.5, 6345223.6): not ours to test
        assume(False)
    assert result == ruckig.Result.Working, result
    return float(traj.duration)


def _assert_plan_within(plan: SCurvePlan, limits: MoveLimits) -> None:
    assert plan.t_jerk_s >= 0.0 and plan.t_acc_s >= 0.0 and plan.t_vel_s >= 0.0
    assert plan.v_peak_rad_s <= limits.velocity_rad_s
    assert plan.a_peak_rad_s2 <= limits.acceleration_rad_s2
    assert plan.jerk_rad_s3 <= limits.jerk_rad_s3 * (1.0 + RTOL)


# --------------------------------------------------------------------------- properties


@PROPS
@given(distance=distances, limits=limits_st)
def test_plan_and_analytic_profile_within_limits(distance: float, limits: MoveLimits) -> None:
    plan = plan_move(distance, limits)
    _assert_plan_within(plan, limits)
    # the analytic profile at the phase boundaries and in between
    bounds = plan.phase_starts_s
    t = np.concatenate([bounds, np.linspace(0.0, plan.duration_s, 2001)])
    pos, vel, acc, jrk = plan.sample(t)
    assert np.all(np.abs(vel) <= limits.velocity_rad_s * (1.0 + RTOL))
    assert np.all(np.abs(acc) <= limits.acceleration_rad_s2 * (1.0 + RTOL))
    assert np.all(np.abs(jrk) <= limits.jerk_rad_s3 * (1.0 + RTOL))
    # the values at the boundaries are the planned peaks (up to the rounding of the boundary
    # times, about 1e-16 * duration)
    _, vb, ab, _ = plan.sample(bounds)
    dt_round = 1e-15 * plan.duration_s
    assert_allclose(abs(vb[3]), plan.v_peak_rad_s, rtol=1e-12, atol=plan.a_peak_rad_s2 * dt_round)
    assert_allclose(
        np.abs(ab[[1, 2, 5, 6]]), plan.a_peak_rad_s2, rtol=1e-12, atol=plan.jerk_rad_s3 * dt_round
    )
    assert_allclose(pos[: len(bounds)][[0, -1]], [0.0, distance], rtol=0, atol=0)
    # distance = v_peak * (accelerate + cruise time)
    t_move = 2.0 * plan.t_jerk_s + plan.t_acc_s + plan.t_vel_s
    assert_allclose(plan.v_peak_rad_s * t_move, abs(distance), rtol=1e-12)


@PROPS
@given(distance=distances, limits=limits_st)
def test_sampled_move_within_limits_monotone_and_exact_at_target(
    distance: float, limits: MoveLimits
) -> None:
    plan = plan_move(distance, limits)
    fs_hz = _fs_for(plan)
    traj = sample_move(plan, fs_hz)
    assert len(traj) == math.ceil(plan.duration_s * fs_hz - 1e-9) + 1
    assert traj.duration_s >= plan.duration_s - 1e-9 / fs_hz
    assert traj.position_rad[0] == 0.0
    assert traj.position_rad[-1] == distance  # exactly
    assert traj.velocity_rad_s[-1] == 0.0 and traj.acceleration_rad_s2[-1] == 0.0
    assert np.max(np.abs(traj.velocity_rad_s)) <= limits.velocity_rad_s * (1.0 + RTOL)
    assert np.max(np.abs(traj.acceleration_rad_s2)) <= limits.acceleration_rad_s2 * (1.0 + RTOL)
    steps = np.diff(traj.position_rad) * math.copysign(1.0, distance)
    assert np.all(steps >= 0.0), steps.min()
    assert np.all(traj.velocity_rad_s * math.copysign(1.0, distance) >= 0.0)
    assert check_within(traj, limits, abs(distance)) == []
    assert peak_excursion_rad(traj) == abs(distance)


@PROPS
@given(distance=distances, limits=limits_st)
def test_duration_matches_ruckig(distance: float, limits: MoveLimits) -> None:
    ours = plan_move(distance, limits).duration_s
    theirs = _ruckig_duration(distance, limits)
    assert abs(ours - theirs) <= 1.0 / FS_HZ
    assert abs(ours - theirs) <= 1e-9 * max(1.0, theirs)


@PROPS
@given(distance=distances, limits=limits_st, t_frac=st.floats(0.0, 1.0))
def test_profile_is_consistent_with_its_derivatives(
    distance: float, limits: MoveLimits, t_frac: float
) -> None:
    """Central differences of pos/vel/acc give vel/acc/jerk (exact for cubics up to h²)."""
    plan = plan_move(distance, limits)
    t = t_frac * plan.duration_s
    h = 1e-4 * plan.t_jerk_s
    bounds = plan.phase_starts_s
    if np.min(np.abs(bounds - t)) < 2.0 * h:
        return  # a phase boundary inside the stencil
    pos, vel, acc, jrk = plan.sample(np.array([t - h, t, t + h]))
    j = plan.jerk_rad_s3
    # rounding of the differences (eps * value / h) and the h² term of a cubic
    tol_v = 1e-9 * plan.v_peak_rad_s + 1e-14 * abs(distance) / h + j * h * h
    tol_a = 1e-9 * plan.a_peak_rad_s2 + 1e-14 * plan.v_peak_rad_s / h
    tol_j = 1e-9 * j + 1e-14 * plan.a_peak_rad_s2 / h
    assert abs((pos[2] - pos[0]) / (2 * h) - vel[1]) <= tol_v
    assert abs((vel[2] - vel[0]) / (2 * h) - acc[1]) <= tol_a
    assert abs((acc[2] - acc[0]) / (2 * h) - jrk[1]) <= tol_j


@settings(derandomize=True, deadline=None, max_examples=60)
@given(
    dists=st.lists(distances, min_size=1, max_size=3),
    limits=limits_st,
    dwell_s=st.floats(0.0, 0.1),
    rest_s=st.floats(0.0, 0.2),
)
def test_program_returns_to_start_and_is_symmetric(
    dists: list[float], limits: MoveLimits, dwell_s: float, rest_s: float
) -> None:
    plans = [plan_move(d, limits) for d in dists]
    fs_hz = min(FS_HZ, 20000.0 / sum(2 * p.duration_s + 2 * dwell_s for p in plans) / 1.2)
    n_rest = math.ceil(rest_s * fs_hz - 1e-9)
    n_dwell = math.ceil(dwell_s * fs_hz - 1e-9)
    prog = build_program([Segment(d, limits) for d in dists], fs_hz, dwell_s, rest_s)
    assert np.all(prog.position_rad[: n_rest + 1] == 0.0)
    assert np.all(prog.position_rad[len(prog) - n_rest - n_dwell - 1 :] == 0.0)
    assert prog.velocity_rad_s[-1] == 0.0 and prog.acceleration_rad_s2[-1] == 0.0
    k = n_rest
    for d, plan in zip(dists, plans, strict=True):
        out = sample_move(plan, fs_hz)
        n = len(out) - 1
        seg_out = slice(k, k + n + 1)
        k += n + n_dwell
        seg_back = slice(k, k + n + 1)
        k += n + n_dwell
        assert np.array_equal(prog.position_rad[seg_out], out.position_rad)
        # the move back is the mirror of the move out, exactly
        assert np.array_equal(prog.position_rad[seg_back], d - out.position_rad)
        assert np.array_equal(prog.velocity_rad_s[seg_back], -out.velocity_rad_s)
        assert np.array_equal(prog.acceleration_rad_s2[seg_back], -out.acceleration_rad_s2)
        assert prog.position_rad[k] == 0.0  # back at the start exactly
    assert k + n_rest + 1 == len(prog)
    assert check_within(prog, limits, max(abs(d) for d in dists)) == []


# --------------------------------------------------------------------------- examples


@pytest.mark.parametrize(
    ("rev", "limits", "t_jerk_s", "t_acc_s", "t_vel_s"),
    [
        (5.0, PAPER_SEGMENTS[0][1], 0.02, 0.03, (10 * math.pi - 3.5) / 50.0),
        (15.0, PAPER_SEGMENTS[1][1], 0.02, 0.04, (30 * math.pi - 9.6) / 120.0),
        (30.0, PAPER_SEGMENTS[2][1], 0.02, 0.18, (60 * math.pi - 44.0) / 200.0),
        (60.0, PAPER_VALIDATION[1], 0.03, 0.17, (120 * math.pi - 46.0) / 200.0),
    ],
)
def test_paper_moves(
    rev: float, limits: MoveLimits, t_jerk_s: float, t_acc_s: float, t_vel_s: float
) -> None:
    plan = plan_move(TWO_PI * rev, limits)
    assert_allclose([plan.t_jerk_s, plan.t_acc_s, plan.t_vel_s], [t_jerk_s, t_acc_s, t_vel_s])
    assert plan.t_vel_s > 0.0 and plan.t_acc_s > 0.0
    assert plan.v_peak_rad_s == limits.velocity_rad_s
    assert plan.a_peak_rad_s2 == limits.acceleration_rad_s2
    assert_allclose(plan.jerk_rad_s3, limits.jerk_rad_s3, rtol=1e-12)
    assert_allclose(plan.duration_s, 4 * t_jerk_s + 2 * t_acc_s + t_vel_s, rtol=1e-12)
    assert_allclose(plan.duration_s, _ruckig_duration(TWO_PI * rev, limits), rtol=0, atol=1e-12)


def test_short_move_does_not_reach_velocity() -> None:
    # 2 rad at 50 rad/s, 1000 rad/s², 5e4 rad/s³: needs 3.5 rad to reach v, a reached from 0.8 rad
    limits = MoveLimits(50.0, 1000.0, 50000.0)
    plan = plan_move(2.0, limits)
    assert plan.t_vel_s == 0.0
    assert plan.a_peak_rad_s2 == 1000.0 and plan.t_acc_s > 0.0
    assert plan.v_peak_rad_s < 50.0
    # v_p² + v_p*a²/j - D*a = 0
    v_p = (-20.0 + math.sqrt(400.0 + 8000.0)) / 2.0
    assert_allclose(plan.v_peak_rad_s, v_p, rtol=1e-12)
    assert_allclose(plan.t_acc_s, v_p / 1000.0 - 0.02, rtol=1e-12)
    assert_allclose(plan.duration_s, _ruckig_duration(2.0, limits), rtol=0, atol=1e-12)


def test_very_short_move_reaches_neither_velocity_nor_acceleration() -> None:
    limits = MoveLimits(50.0, 1000.0, 50000.0)
    plan = plan_move(-0.5, limits)  # below 2*a³/j² = 0.8 rad
    assert plan.t_vel_s == 0.0 and plan.t_acc_s == 0.0
    t_j = (0.5 / (2.0 * 50000.0)) ** (1.0 / 3.0)
    assert_allclose(plan.t_jerk_s, t_j, rtol=1e-12)
    assert_allclose(plan.a_peak_rad_s2, 50000.0 * t_j, rtol=1e-12)
    assert plan.a_peak_rad_s2 < 1000.0
    assert_allclose(plan.v_peak_rad_s, 50000.0 * t_j**2, rtol=1e-12)
    assert_allclose(plan.duration_s, 4.0 * t_j, rtol=1e-12)
    assert_allclose(plan.duration_s, _ruckig_duration(-0.5, limits), rtol=0, atol=1e-12)
    traj = sample_move(plan, FS_HZ)
    assert traj.position_rad[-1] == -0.5
    assert np.all(np.diff(traj.position_rad) <= 0.0)
    assert np.all(traj.velocity_rad_s <= 0.0)


def test_velocity_limit_below_acceleration_reach() -> None:
    # v*j < a²: the acceleration limit is never reached even on a long move
    limits = MoveLimits(10.0, 1000.0, 50000.0)
    plan = plan_move(100.0, limits)
    assert plan.t_acc_s == 0.0 and plan.t_vel_s > 0.0
    assert_allclose(plan.a_peak_rad_s2, math.sqrt(10.0 * 50000.0), rtol=1e-12)
    assert_allclose(plan.duration_s, _ruckig_duration(100.0, limits), rtol=0, atol=1e-12)


def test_zero_distance_is_an_empty_move() -> None:
    plan = plan_move(0.0, MoveLimits(1.0, 1.0, 1.0))
    assert plan.duration_s == 0.0
    pos, vel, acc, jrk = plan.sample(np.array([-1.0, 0.0, 1.0]))
    for arr in (pos, vel, acc, jrk):
        assert np.array_equal(arr, np.zeros(3))
    traj = sample_move(plan, FS_HZ)
    assert len(traj) == 1 and traj.position_rad[0] == 0.0 and traj.duration_s == 0.0


def test_sample_outside_the_move_is_at_rest() -> None:
    plan = plan_move(-3.0, MoveLimits(50.0, 1000.0, 50000.0))
    pos, vel, acc, jrk = plan.sample(np.array([[-1.0, 0.0], [plan.duration_s, 10.0]]))
    assert pos.shape == (2, 2)
    assert_allclose(pos, [[0.0, 0.0], [-3.0, -3.0]], rtol=0, atol=0)
    assert np.array_equal(vel[[0, 1, 1], [0, 0, 1]], np.zeros(3))
    assert np.all(acc == 0.0)
    assert jrk[0, 1] == -plan.jerk_rad_s3 and jrk[1, 1] == 0.0


def test_paper_program_duration_and_limits() -> None:
    segments = [Segment(TWO_PI * rev, lim) for rev, lim in PAPER_SEGMENTS]
    prog = build_program(segments, FS_HZ, dwell_s=0.05, rest_s=0.1)
    moves = sum(
        2 * math.ceil(plan_move(s.distance_rad, s.limits).duration_s * FS_HZ) for s in segments
    )
    assert len(prog) == 1 + 2 * 250 + 6 * 125 + moves
    assert len(prog) == 14885  # the paper axis program: about 6 s
    assert_allclose(prog.duration_s, 5.9536, rtol=0, atol=1e-12)
    assert_allclose(prog.t_s[-1], prog.duration_s)
    assert prog.position_rad[0] == 0.0 and prog.position_rad[-1] == 0.0
    assert len(prog.plans) == 6
    assert peak_excursion_rad(prog) == TWO_PI * 30.0
    assert check_within(prog, PAPER_SAFETY, PAPER_TRAVEL_RAD) == []
    # the program holds constant acceleration, constant velocity and reversals
    assert np.any(np.abs(prog.acceleration_rad_s2) == 2000.0)
    assert np.sum(np.abs(prog.velocity_rad_s) == 200.0) > 1000
    assert np.any(prog.velocity_rad_s > 0) and np.any(prog.velocity_rad_s < 0)


def test_check_within_reports_each_violation() -> None:
    prog = build_program([Segment(TWO_PI * 30.0, PAPER_SEGMENTS[2][1])], FS_HZ, 0.05, 0.1)
    problems = check_within(prog, MoveLimits(150.0, 500.0, 10000.0), travel_rad=100.0)
    assert len(problems) == 4
    for word in ("excursion", "speed", "acceleration", "jerk"):
        assert any(p.startswith(word) for p in problems), problems
    # a hair over the limit is tolerated, a bit more is not
    exact = MoveLimits(200.0, 1000.0, 50000.0)
    assert check_within(prog, exact, travel_rad=TWO_PI * 30.0 * (1 - 1e-10)) == []
    assert len(check_within(prog, exact, travel_rad=TWO_PI * 30.0 * (1 - 1e-8))) == 1


def test_check_within_without_plans_uses_samples() -> None:
    traj = Trajectory(100.0, np.array([0.0, 0.0, 0.1]), np.zeros(3), np.array([0.0, 0.0, 5.0]))
    problems = check_within(traj, MoveLimits(1.0, 10.0, 400.0), travel_rad=1.0)
    assert problems == ["jerk 500 rad/s³ exceeds the limit 400 rad/s³"]


def test_concatenate_and_hold() -> None:
    a = sample_move(plan_move(1.0, MoveLimits(50.0, 1000.0, 50000.0)), FS_HZ)
    h = hold(FS_HZ, 0.01)
    assert len(h) == 26 and np.all(h.position_rad == 0.0)
    joined = concatenate([a, h, a])
    assert len(joined) == 2 * len(a) + len(h) - 2
    assert joined.position_rad[-1] == 2.0
    assert_allclose(joined.duration_s, 2 * a.duration_s + h.duration_s)
    assert len(joined.plans) == 2
    with pytest.raises(ValueError, match="fs_hz"):
        concatenate([a, hold(1000.0, 0.01)])
    with pytest.raises(ValueError, match="velocity jumps"):
        concatenate([a, Trajectory(FS_HZ, np.zeros(2), np.ones(2), np.zeros(2))])
    with pytest.raises(ValueError):
        concatenate([])


@pytest.mark.parametrize(
    "args",
    [(0.0, 1.0, 1.0), (1.0, -1.0, 1.0), (1.0, 1.0, math.inf), (math.nan, 1.0, 1.0)],
)
def test_move_limits_validate(args: tuple[float, float, float]) -> None:
    with pytest.raises(ValueError, match="must be finite and > 0"):
        MoveLimits(*args)


def test_bad_inputs_raise() -> None:
    limits = MoveLimits(1.0, 1.0, 1.0)
    with pytest.raises(ValueError):
        plan_move(math.nan, limits)
    with pytest.raises(ValueError, match="fs_hz"):
        sample_move(plan_move(1.0, limits), 0.0)
    with pytest.raises(ValueError, match="dwell_s"):
        build_program([Segment(1.0, limits)], FS_HZ, -0.1, 0.1)
    with pytest.raises(ValueError):
        build_program([], FS_HZ, 0.1, 0.1)
    with pytest.raises(ValueError, match="equal lengths"):
        Trajectory(FS_HZ, np.zeros(3), np.zeros(2), np.zeros(3))
