"""The simulated axis (canfftune_sim.plant): exact integration, stiction, reversals, sensors."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scipy.linalg import expm

from canfftune_sim import Plant, SimConfig
from canfftune_sim.plant import flow_coefficients

PAPER = SimConfig()  # defaults: the paper's axis (table 2)


def _cfg(**kw: object) -> SimConfig:
    return dataclasses.replace(PAPER, **kw)


# ---------------------------------------------------------------- independent reference
def _reference(cfg: SimConfig, commands: np.ndarray, substeps: int = 50) -> np.ndarray:
    """RK4, ``substeps`` per cycle (~5e-12 at 50); zero crossings, breakaway by bisection.

    Written separately from the plant: friction evaluated from the direction, stiction from the
    torque band, no closed forms. Returns theta [rad] at the end of each cycle.
    """
    j, b_v, kt, ma, tau = (
        cfg.j_kgm2,
        cfg.b_nms_per_rad,
        cfg.kt_nm_per_a,
        cfg.ma_nm,
        cfg.current_loop_tau_s,
    )
    ds = cfg.static_excess_nm
    ws = cfg.stribeck_speed_rad_s

    def friction(w: float, d: int) -> float:
        mf = cfg.mf_nm if d > 0 else cfg.mf_negative_nm
        if ws is not None:
            mf += ds * math.exp(-((w / ws) ** 2))
        return d * mf

    def deriv(x: tuple[float, float, float], u: float, d: int) -> tuple[float, float, float]:
        i, w, _ = x
        if d == 0:
            return (u - i) / tau, 0.0, 0.0
        return (u - i) / tau, (kt * i - b_v * w - friction(w, d) - ma) / j, w

    def rk4(
        x: tuple[float, float, float], u: float, d: int, h: float
    ) -> tuple[float, float, float]:
        k1 = deriv(x, u, d)
        k2 = deriv(tuple(a + 0.5 * h * b for a, b in zip(x, k1, strict=True)), u, d)
        k3 = deriv(tuple(a + 0.5 * h * b for a, b in zip(x, k2, strict=True)), u, d)
        k4 = deriv(tuple(a + h * b for a, b in zip(x, k3, strict=True)), u, d)
        return tuple(
            a + h / 6.0 * (p + 2 * q + 2 * r + s)
            for a, p, q, r, s in zip(x, k1, k2, k3, k4, strict=True)
        )

    def decide(i: float) -> int:
        ta = kt * i - ma
        if ta > cfg.mf_nm + ds:
            return 1
        if ta < -(cfg.mf_negative_nm + ds):
            return -1
        return 0

    def event(x: tuple[float, float, float], u: float, d: int, h: float) -> bool:
        y = rk4(x, u, d, h)
        return d * y[1] < 0.0 if d else decide(y[0]) != 0

    x = (0.0, 0.0, 0.0)
    d = decide(0.0)
    out = []
    h_nom = cfg.cycle_s / substeps
    for u in commands:
        u = min(max(u, -cfg.current_limit_a), cfg.current_limit_a)
        for _ in range(substeps):
            left = h_nom
            while left > 0.0:
                if not event(x, u, d, left):
                    x = rk4(x, u, d, left)
                    break
                lo, hi = 0.0, left
                for _ in range(80):
                    mid = 0.5 * (lo + hi)
                    lo, hi = (mid, hi) if not event(x, u, d, mid) else (lo, mid)
                x = rk4(x, u, d, hi)
                x = (x[0], 0.0, x[2])
                d = decide(x[0])
                left -= hi
        out.append(x[2])
    return np.array(out)


def _run(cfg: SimConfig, commands: np.ndarray) -> np.ndarray:
    plant = Plant(cfg)
    plant.direction = 0
    out = []
    for u in commands:
        plant.step(float(u))
        out.append(plant.theta_rad)
    return np.array(out)


# ---------------------------------------------------------------- closed form
@pytest.mark.parametrize(
    ("a", "b", "t"),
    [
        (20.0, 1250.0, 4e-4),  # paper axis, one cycle
        (0.0, 1250.0, 4e-4),  # B = 0
        (1250.0, 1250.0, 4e-4),  # B/J = 1/tau (double pole)
        (1250.0 + 1e-7, 1250.0, 4e-4),
        (20.0, 1250.0, 1e-9),  # tiny piece after an event
        (1e5, 10.0, 4e-4),  # heavy damping
        (20.0, 1e5, 4e-4),  # fast current loop
    ],
)
def test_flow_coefficients_match_matrix_exponential(a: float, b: float, t: float) -> None:
    # state [i-u, w, theta, 1] with unit Kt/J and unit constant acceleration
    m = np.array([[-b, 0, 0, 0], [1, -a, 0, 1], [0, 1, 0, 0], [0, 0, 0, 0]], dtype=float)
    e = expm(m * t)
    expected = (e[1, 1], e[0, 0], e[1, 3], e[2, 3], e[1, 0], e[2, 0])
    assert_allclose(flow_coefficients(a, b, t), expected, rtol=1e-12)


# ---------------------------------------------------------------- exactness
def test_moving_steps_are_exact() -> None:
    """One direction, random commands: the per-cycle closed form vs a 50-substep RK4."""
    rng = np.random.default_rng(3)
    commands = 8.0 + 4.0 * rng.standard_normal(150)
    theta = _run(PAPER, commands)
    ref = _reference(PAPER, commands)
    assert theta[-1] > 1.0
    assert np.max(np.abs(theta - ref)) < 1e-9 * np.max(np.abs(ref))


@pytest.mark.parametrize(
    "cfg",
    [PAPER, _cfg(b_nms_per_rad=0.0), _cfg(ms_nm=0.8), _cfg(mf_neg_nm=0.2, ma_nm=0.3)],
    ids=["paper", "no-viscous", "static>kinetic", "asymmetric"],
)
def test_reversals_and_sticking_are_exact(cfg: SimConfig) -> None:
    """Reversals, sticking and breakaway split inside the cycle, vs the bisection reference."""
    k = np.arange(150)
    commands = 2.0 + 6.0 * np.sin(2 * math.pi * k / 60.0)
    commands[100:115] = 2.0  # within the stiction band for Ma = 1: comes to rest and sticks
    theta = _run(cfg, commands)
    ref = _reference(cfg, commands)
    assert np.ptp(ref) > 0.01
    assert np.max(np.abs(theta - ref)) < 1e-9 * np.max(np.abs(ref))


@settings(
    max_examples=20, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
@given(
    mf=st.floats(0.0, 2.0),
    excess=st.floats(0.0, 0.5),
    mf_neg=st.floats(0.0, 2.0),
    ma=st.floats(-2.0, 2.0),
    b=st.floats(0.0, 1.0),
    j=st.floats(2e-4, 1e-2),
    tau=st.floats(2e-4, 3e-3),
    seed=st.integers(0, 2**16),
)
def test_random_axes_are_exact(
    mf: float, excess: float, mf_neg: float, ma: float, b: float, j: float, tau: float, seed: int
) -> None:
    cfg = _cfg(
        mf_nm=mf,
        ms_nm=mf + excess,
        mf_neg_nm=mf_neg,
        ma_nm=ma,
        b_nms_per_rad=b,
        j_kgm2=j,
        current_loop_tau_s=tau,
    )
    rng = np.random.default_rng(seed)
    commands = np.repeat(rng.normal(0.0, 4.0, 20), 3)  # changes every 3 cycles
    theta = _run(cfg, commands)
    ref = _reference(cfg, commands)
    # relative to the travel, with 1e-9 rad as the floor for axes that barely move
    assert np.max(np.abs(theta - ref)) <= 1e-9 * max(np.max(np.abs(ref)), 1.0)


def test_stribeck_substeps_are_accurate() -> None:
    """Stribeck is integrated with frozen-friction substeps: second order, ~7e-7 at 16."""
    cfg = _cfg(ms_nm=0.8, stribeck_speed_rad_s=2.0)
    k = np.arange(120)
    commands = 2.0 + 4.0 * np.sin(2 * math.pi * k / 60.0)
    ref = _reference(cfg, commands)
    errors = []
    for substeps in (16, 32):
        plant = Plant(cfg, stribeck_substeps=substeps)
        theta = []
        for u in commands:
            plant.step(float(u))
            theta.append(plant.theta_rad)
        errors.append(np.max(np.abs(np.array(theta) - ref)) / np.max(np.abs(ref)))
    assert errors[0] < 2e-6
    assert errors[1] < errors[0] / 3.0


# ---------------------------------------------------------------- friction behaviour
def test_stiction_holds_below_breakaway_and_releases_above() -> None:
    cfg = _cfg(ma_nm=0.0, ms_nm=0.6)  # breakaway 0.6 N·m, kinetic 0.5 N·m
    plant = Plant(cfg)
    for _ in range(2500):
        plant.step(0.599 / cfg.kt_nm_per_a)
    assert plant.theta_rad == 0.0 and plant.w_rad_s == 0.0 and plant.stuck
    for _ in range(20):  # the current rises with tau = 0.8 ms
        plant.step(0.601 / cfg.kt_nm_per_a)
    assert plant.direction == 1 and plant.w_rad_s > 0.0
    for _ in range(100):  # once moving, kinetic friction (0.5) is overcome by 0.55
        plant.step(0.55 / cfg.kt_nm_per_a)
    assert plant.w_rad_s > 0.0 and not plant.stuck


def test_gravity_against_static_friction() -> None:
    plant = Plant(PAPER)  # Ma = 1 N·m, static 0.5 N·m
    hold_a = PAPER.ma_nm / PAPER.kt_nm_per_a
    for u in (hold_a, hold_a + 0.99, hold_a - 0.99):
        plant.i_a = u
        for _ in range(500):
            plant.step(u)
        assert plant.theta_rad == 0.0
    plant.step(0.0)  # current decays: gravity wins
    for _ in range(10):
        plant.step(0.0)
    assert plant.direction == -1 and plant.theta_rad < 0.0


def test_breakaway_instant() -> None:
    """With a constant command the torque crosses the band edge at t = -tau*ln(1 - Ms/(Kt*u))."""
    cfg = _cfg(ma_nm=0.0, b_nms_per_rad=0.0)
    u = 5.0
    plant = Plant(cfg)
    plant.step(u)
    tau, kt, t = cfg.current_loop_tau_s, cfg.kt_nm_per_a, cfg.cycle_s
    tb = -tau * math.log(1.0 - cfg.mf_nm / (kt * u))
    assert 0.0 < tb < t
    # J w(t) = Kt*u*(t - tb) - Kt*u*tau*(e^{-tb/tau} - e^{-t/tau}) - Mf*(t - tb)
    w = (
        kt * u * (t - tb)
        - kt * u * tau * (math.exp(-tb / tau) - math.exp(-t / tau))
        - cfg.mf_nm * (t - tb)
    ) / cfg.j_kgm2
    assert_allclose(plant.w_rad_s, w, rtol=1e-12)


def test_no_chatter_at_reversal() -> None:
    """A slow command ramp through zero: + -> rest -> -, each change once, no sign flicker."""
    cfg = _cfg(ma_nm=0.0)
    plant = Plant(cfg)
    n = 2500
    directions = []
    for k in range(n):
        plant.step(2.0 - 4.0 * k / n)
        directions.append(plant.direction)
        assert plant.w_rad_s * plant.direction >= 0.0
        assert (plant.w_rad_s == 0.0) or plant.direction != 0
    d = np.array(directions)
    changes = np.nonzero(np.diff(d))[0]
    assert d[changes].tolist() == [0, 1, 0]
    assert d[changes + 1].tolist() == [1, 0, -1]
    # at rest exactly while the torque is inside the band (|Kt*i| <= 0.5): stays at rest
    stuck = np.nonzero(d == 0)[0]
    assert stuck[-1] - stuck[np.searchsorted(stuck, changes[1] + 1)] > 100


def test_fast_reversal_without_sticking() -> None:
    cfg = _cfg(ma_nm=0.0)
    plant = Plant(cfg)
    for _ in range(100):
        plant.step(10.0)
    seen = []
    for _ in range(200):
        plant.step(-10.0)
        seen.append(plant.direction)
    assert 0 not in seen  # |Kt*i| > static friction at the crossing: straight through
    assert seen[-1] == -1


# ---------------------------------------------------------------- energy, speed
def test_energy_balance_falling_under_gravity() -> None:
    cfg = _cfg(b_nms_per_rad=0.0, mf_nm=0.3)
    plant = Plant(cfg)
    for _ in range(2500):
        plant.step(0.0)
    kinetic = 0.5 * cfg.j_kgm2 * plant.w_rad_s**2
    assert_allclose(kinetic, (cfg.ma_nm - cfg.mf_nm) * abs(plant.theta_rad), rtol=1e-12)
    assert_allclose(plant.w_rad_s, -(cfg.ma_nm - cfg.mf_nm) / cfg.j_kgm2 * 1.0, rtol=1e-12)


def test_terminal_velocity() -> None:
    plant = Plant(PAPER)
    u = 10.0
    for _ in range(25000):  # 10 s >> J/B = 50 ms
        plant.step(u)
    expected = (PAPER.kt_nm_per_a * u - PAPER.mf_nm - PAPER.ma_nm) / PAPER.b_nms_per_rad
    assert_allclose(plant.w_rad_s, expected, rtol=1e-12)
    assert_allclose(plant.i_a, u, rtol=1e-12)


def test_current_limit() -> None:
    plant = Plant(PAPER)
    for _ in range(100):
        plant.step(1e6)
    assert_allclose(plant.i_a, PAPER.current_limit_a, rtol=1e-12)


# ---------------------------------------------------------------- sensors
def test_encoder_quantisation() -> None:
    for quantise in (False, True):
        plant = Plant(_cfg(quantise_encoder=quantise))
        for theta in (0.0, 1.2345, -1.2345, 1e-9, -1e-9):
            plant.theta_rad = theta
            exact = theta * 10000 / (2 * math.pi)
            assert_allclose(plant.position_counts_exact, exact, rtol=1e-15)
            expected = math.floor(exact) if quantise else exact
            assert plant.encoder_counts == expected


def test_current_noise_seeded() -> None:
    cfg = _cfg(current_noise_a=0.2)

    def measured(seed: int) -> np.ndarray:
        plant = Plant(cfg, seed=seed)
        plant.brake = True
        out = []
        for _ in range(5000):
            out.append((plant.current_measured_a, plant.i_a))
            plant.step(1.0)
        return np.array(out)

    a, b, c = measured(5), measured(5), measured(6)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    noise = a[:, 0] - a[:, 1]
    assert abs(np.std(noise) - 0.2) < 0.01 and abs(np.mean(noise)) < 0.01
    # the loop regulates the measured value: the true current is the command minus filtered noise
    assert abs(np.mean(a[1000:, 1]) - 1.0) < 0.01
    assert 0.02 < np.std(a[1000:, 1]) < 0.2


def test_brake_holds() -> None:
    plant = Plant(PAPER)
    plant.brake = True
    for _ in range(100):
        plant.step(20.0)
    assert plant.theta_rad == 0.0 and plant.w_rad_s == 0.0
    assert_allclose(plant.i_a, 20.0, rtol=1e-9)
