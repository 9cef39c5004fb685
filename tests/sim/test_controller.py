"""The drive's PID + feedforward (canfftune_sim.controller)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from canfftune_sim import Controller, Plant, SimConfig
from canfftune_sim.config import KAFF_INPUTS, KB_INPUTS
from canfftune_sim.controller import demand_derivatives, feedforward_inputs, unit_factors

PAPER = SimConfig()


def test_central_differences_with_held_ends() -> None:
    p = np.array([0.0, 1.0, 4.0, 9.0, 16.0])
    vel, acc = demand_derivatives(p)
    assert_allclose(vel, [0.5, 2.0, 4.0, 6.0, 3.5])
    assert_allclose(acc, [1.0, 2.0, 2.0, 2.0, -7.0])
    vel, acc = demand_derivatives([5.0])
    assert vel.tolist() == [0.0] and acc.tolist() == [0.0]


def test_unit_factors() -> None:
    fs, kdp = PAPER.fs_hz, PAPER.position_counts_per_rev
    expected_acc = {
        "counts/sample^2": 1.0,
        "counts/s^2": fs**2,
        "rad/s^2": fs**2 * 2 * math.pi / kdp,
        "rev/s^2": fs**2 / kdp,
    }
    expected_vel = {
        "counts/sample": 1.0,
        "counts/s": fs,
        "rad/s": fs * 2 * math.pi / kdp,
        "rev/s": fs / kdp,
    }
    for ka, kb in zip(KAFF_INPUTS, KB_INPUTS, strict=True):
        cfg = dataclasses.replace(PAPER, kaff_input=ka, kb_input=kb)
        assert_allclose(unit_factors(cfg), (expected_acc[ka], expected_vel[kb]), rtol=1e-15)


def _si_gains(cfg: SimConfig, j: float, b: float) -> tuple[float, float]:
    """Kaff, KB from J [kg·m²], B [N·m·s/rad] for the config's input units (written out)."""
    kdt, kt, kdp, fs = (
        cfg.current_counts_per_a,
        cfg.kt_nm_per_a,
        cfg.position_counts_per_rev,
        cfg.fs_hz,
    )
    per_acc = {  # SI acceleration [rad/s^2] per unit of kaff_input
        "counts/sample^2": 2 * math.pi * fs**2 / kdp,
        "counts/s^2": 2 * math.pi / kdp,
        "rad/s^2": 1.0,
        "rev/s^2": 2 * math.pi,
    }[cfg.kaff_input]
    per_vel = {
        "counts/sample": 2 * math.pi * fs / kdp,
        "counts/s": 2 * math.pi / kdp,
        "rad/s": 1.0,
        "rev/s": 2 * math.pi,
    }[cfg.kb_input]
    return j * per_acc * kdt / kt, b * per_vel * kdt / kt


@pytest.mark.parametrize(("kaff_input", "kb_input"), list(zip(KAFF_INPUTS, KB_INPUTS, strict=True)))
def test_feedforward_is_the_same_torque_in_every_unit(kaff_input: str, kb_input: str) -> None:
    cfg = dataclasses.replace(PAPER, kaff_input=kaff_input, kb_input=kb_input)
    t = np.arange(200) / cfg.fs_hz
    p = 3000.0 * np.sin(2 * math.pi * 5.0 * t)  # counts
    ctrl = Controller(cfg)
    ctrl.kaff, ctrl.kb = _si_gains(cfg, PAPER.j_kgm2, PAPER.b_nms_per_rad)
    ff = ctrl.feedforward(p)
    # the torque the feedforward asks for, in SI, from the same central differences
    vel, acc = demand_derivatives(p)
    rad = 2 * math.pi / cfg.position_counts_per_rev
    torque = PAPER.j_kgm2 * acc * rad * cfg.fs_hz**2 + PAPER.b_nms_per_rad * vel * rad * cfg.fs_hz
    assert_allclose(ff, torque / cfg.kt_nm_per_a * cfg.current_counts_per_a, rtol=1e-12, atol=1e-9)


def test_method_gain_formulas_in_counts_per_sample() -> None:
    """METHOD.md: Kaff = 2π J Kdt Fs²/(Kt Kdp), KB = 2π B Kdt Fs/(Kt Kdp)."""
    kaff, kb = _si_gains(PAPER, PAPER.j_kgm2, PAPER.b_nms_per_rad)
    assert_allclose(kaff, 2 * math.pi * 0.001 * 1000 * 2500**2 / (0.5 * 10000), rtol=1e-15)
    assert_allclose(kb, 2 * math.pi * 0.02 * 1000 * 2500 / (0.5 * 10000), rtol=1e-15)


def test_sign_and_constant_terms() -> None:
    ctrl = Controller(PAPER)
    ctrl.kfff, ctrl.kc = 1000.0, 2000.0
    p = np.array([0.0, 0.0, 1.0, 3.0, 3.0, 2.0, 2.0, 2.0])
    ff = ctrl.feedforward(p)
    assert_allclose(ff, 2000.0 + 1000.0 * np.array([0, 1, 1, 1, -1, -1, 0, 0]))


def test_feedforward_lead() -> None:
    p = np.cumsum(np.cumsum(np.r_[np.zeros(5), np.ones(10), -np.ones(10), np.zeros(5)]))
    a0, v0, s0 = feedforward_inputs(p, PAPER, 0.0)
    a3, v3, s3 = feedforward_inputs(p, PAPER, 3.0)
    assert_allclose(a3[:-3], a0[3:])
    assert_allclose(v3[:-3], v0[3:])
    assert_allclose(s3[:-3], s0[3:])
    assert np.all(a3[-3:] == 0.0) and np.all(v3[-3:] == 0.0)  # the table is held past its end
    a_half, v_half, _ = feedforward_inputs(p, PAPER, 0.5)
    assert_allclose(v_half[:-1], 0.5 * (v0[:-1] + v0[1:]))
    assert_allclose(a_half[:-1], 0.5 * (a0[:-1] + a0[1:]))
    assert_allclose([v_half[-1], a_half[-1]], [0.5 * v0[-1], 0.5 * a0[-1]])
    with pytest.raises(ValueError, match="lead"):
        feedforward_inputs(p, PAPER, -1.0)


def test_pid_arithmetic() -> None:
    ctrl = Controller(PAPER)
    ctrl.kp, ctrl.ki, ctrl.kd = 2.0, 100.0, 0.01
    fs = PAPER.fs_hz
    errors = [10.0, 12.0, 7.0, -3.0]
    integral, prev = 0.0, 0.0
    for e in errors:
        integral += e / fs  # the integral includes the present error
        expected = 2.0 * e + 100.0 * integral + 0.01 * (e - prev) * fs
        prev = e
        assert_allclose(ctrl.command(e, 5.0), expected + 5.0, rtol=1e-15)
    ctrl.reset(e_prev=1.0)
    assert ctrl.integral == 0.0
    assert_allclose(ctrl.command(1.0, 0.0), 2.0 + 100.0 / fs, rtol=1e-15)


def test_saturation_and_following_error() -> None:
    ctrl = Controller(PAPER)
    assert ctrl.current_limit_counts == 30000.0
    ctrl.current_limit_counts = 500.0
    assert ctrl.command(1e6, 0.0) == 500.0
    ctrl.reset()
    assert ctrl.command(-1e6, 0.0) == -500.0
    ctrl.following_error_counts = 100.0
    assert not ctrl.following_error_exceeded(100.0)
    assert ctrl.following_error_exceeded(-100.5)


def _step_response(cfg: SimConfig, step_counts: float, n: int = 250) -> np.ndarray:
    """Position at each cycle start after a demand step at cycle 0, closed loop (counts)."""
    plant = Plant(cfg)
    plant.direction = 1  # no friction configured: the direction only picks a zero torque
    ctrl = Controller(cfg)
    out = []
    for _ in range(n):
        p = plant.encoder_counts
        out.append(p)
        u = ctrl.command(step_counts - p, 0.0)
        plant.step(u / cfg.current_counts_per_a)
    return np.array(out)


def _settling_ms(y: np.ndarray, band: float, fs: float) -> float:
    outside = np.nonzero(np.abs(y - 1.0) > band)[0]
    return (outside[-1] + 1) / fs * 1e3


def test_step_response_of_the_shipped_gains() -> None:
    """METHOD.md: 1.99 % overshoot, settling 6.4 ms (2 %), 5.6 ms (5 %), Mf = Ma = B = 0.

    Linear range (a 10-count step: the derivative kick of Kd*Fs = 1083 current counts per count
    saturates 30 A above ~27 counts), sampled at the cycle starts.
    """
    cfg = dataclasses.replace(PAPER, mf_nm=0.0, ma_nm=0.0, b_nms_per_rad=0.0)
    y = _step_response(cfg, 10.0, n=1000) / 10.0
    overshoot_pct = (y.max() - 1.0) * 100.0
    assert round(overshoot_pct, 2) == 1.99  # 1.988 %: 1.986 in the first 100 ms
    assert _settling_ms(y, 0.02, cfg.fs_hz) == pytest.approx(6.4)
    assert _settling_ms(y, 0.05, cfg.fs_hz) == pytest.approx(5.6)
    # linear: the same shape at any size once the current limit is out of the way
    big = dataclasses.replace(cfg, current_limit_a=1e9)
    assert_allclose(_step_response(big, 1e5, n=1000) / 1e5, y, rtol=1e-9, atol=1e-12)


def test_large_step_saturates() -> None:
    """A 1000-count step at 30 A: the kick saturates; no anti-windup, so it overshoots a lot."""
    cfg = dataclasses.replace(PAPER, mf_nm=0.0, ma_nm=0.0, b_nms_per_rad=0.0)
    y = _step_response(cfg, 1000.0, n=2500) / 1000.0
    assert y.max() > 1.5  # 72 % at 380 ms: the slow, lightly damped mode of these gains
    assert _settling_ms(y, 0.02, cfg.fs_hz) > 100.0
