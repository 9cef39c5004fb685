"""SimAxis: program, recorder, state machine, determinism and fidelity on the paper's axis."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose
from ruckig import InputParameter, Result, Ruckig, Trajectory

from canfftune_sim import SimAxis, SimConfig, load_sim_config

PROFILES = Path(__file__).resolve().parents[2] / "profiles"
PAPER = load_sim_config(PROFILES / "paper-axis.toml")
NOISY = load_sim_config(PROFILES / "paper-axis-noisy.toml")
LSB = PAPER.program_lsb_per_count
ALL = 0b11111


def s_curve(
    distance_rad: float, v_rad_s: float, a_rad_s2: float, j_rad_s3: float, fs: float
) -> np.ndarray:
    """Jerk-limited move from rest to rest with ruckig, sampled at fs [rad]."""
    inp = InputParameter(1)
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [0.0], [0.0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [distance_rad], [0.0], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v_rad_s], [a_rad_s2], [j_rad_s3]
    traj = Trajectory(1)
    assert Ruckig(1).calculate(inp, traj) == Result.Working
    n = math.ceil(traj.duration * fs) + 1
    return np.array([traj.at_time(min(k / fs, traj.duration))[0][0] for k in range(n)])


def to_table(p_counts: np.ndarray, rest: int) -> np.ndarray:
    p = np.concatenate([np.zeros(rest), p_counts, np.full(rest, p_counts[-1])])
    return np.round(p * LSB).astype(np.int32)


@pytest.fixture(scope="module")
def validation_table() -> np.ndarray:
    """The paper's 600 000-count move at 200 rad/s, 1000 rad/s², 30 ms jerk phases."""
    cpr = PAPER.counts_per_rad
    p = s_curve(600000 / cpr, 200.0, 1000.0, 1000.0 / 0.03, PAPER.fs_hz) * cpr
    assert_allclose(p[-1], 600000.0, rtol=1e-12)
    return to_table(p, rest=250)


def true_gains(cfg: SimConfig) -> dict[str, float]:
    """METHOD.md's unit-correct gains for counts/sample inputs, from the true parameters."""
    kdt, kt, kdp, fs = (
        cfg.current_counts_per_a,
        cfg.kt_nm_per_a,
        cfg.position_counts_per_rev,
        cfg.fs_hz,
    )
    return {
        "kaff": 2 * math.pi * cfg.j_kgm2 * kdt * fs**2 / (kt * kdp),
        "kb": 2 * math.pi * cfg.b_nms_per_rad * kdt * fs / (kt * kdp),
        "kfff": cfg.mf_nm * kdt / kt,
        "kc": cfg.ma_nm * kdt / kt,
    }


def peak_error(
    cfg: SimConfig, table: np.ndarray, gains: dict[str, float], lead: float = 0.0
) -> float:
    """Peak |demand - actual| [counts] over the program, started right after enabling."""
    axis = SimAxis(cfg)
    axis.enabled = True
    for name, value in gains.items():
        setattr(axis, name, value)
    axis.ff_lead_cycles = lead
    axis.start_program(table, 0b00011, table.size)
    assert not axis.advance(table.size)
    rec = axis.recording()
    return float(np.max(np.abs(rec[:, 0].astype(np.float64) - rec[:, 1])))


def _enabled(cfg: SimConfig = PAPER, **kw: object) -> SimAxis:
    axis = SimAxis(dataclasses.replace(cfg, **kw) if kw else cfg)
    axis.enabled = True
    return axis


# ---------------------------------------------------------------- program and recorder
def test_program_plays_and_holds_the_last_entry() -> None:
    axis = _enabled(mf_nm=0.0, ma_nm=0.0, b_nms_per_rad=0.0)
    table = (np.arange(100) * 10 * LSB).astype(np.int32)
    assert axis.program_status == 0
    axis.start_program(table, ALL, 1000)
    assert axis.program_status == 1 and axis.program_length == 100
    assert axis.advance(40)
    assert axis.program_position == 40 and axis.cycle == 40
    assert not axis.advance(100)
    assert axis.program_status == 2 and axis.program_position == 100 and axis.cycle == 140
    assert axis.recording_count == 100  # recording ends with the program
    assert axis.demand_counts == 990.0
    axis.hold(10000)  # the shipped PID's slow, lightly damped mode takes seconds
    assert abs(axis.position_counts - 990) <= 5
    assert axis.cycle == 10140


def test_recording_follows_the_timing_convention() -> None:
    axis = _enabled(NOISY)
    axis.kc = 2000.0
    axis.hold(500)
    p0 = axis.position_counts
    base = axis.demand_counts  # where the axis is held: the encoder value at enabling
    table = (np.round(2000 * (1 - np.cos(np.linspace(0, np.pi, 300)))) * LSB).astype(np.int32)
    i_before = axis.current_counts
    axis.start_program(table, ALL, 200)
    axis.advance(300)
    rec = axis.recording()
    assert rec.dtype == np.float32 and rec.shape == (200, 5)
    demand, actual, vel, cmd, cur = rec.T.astype(np.float64)
    assert_allclose(demand, base + table[:200] / LSB)  # relative to the held demand
    assert actual[0] == p0  # sampled at the start of cycle 0, before its command acts
    assert cur[0] == np.float32(i_before)
    assert np.all(actual == np.floor(actual))  # quantised encoder
    assert_allclose(vel[1:], np.diff(actual) * PAPER.fs_hz, rtol=1e-6)  # backward difference
    assert np.all(np.abs(cmd) <= axis.current_limit_counts)
    assert np.std(cur - cmd) > 50  # measured current is noisy (0.2 A = 200 counts)


def test_channel_selection() -> None:
    table = (np.arange(50) * LSB).astype(np.int32)
    full = _enabled()
    full.start_program(table, ALL, 50)
    full.advance(50)
    for mask in (0b00001, 0b10100, 0b01010, 0):
        axis = _enabled()
        axis.start_program(table, mask, 30)
        axis.advance(50)
        cols = [c for c in range(5) if mask >> c & 1]
        assert_allclose(axis.recording(), full.recording()[:30, cols])


def test_start_needs_enable_and_checks_arguments() -> None:
    axis = SimAxis(PAPER)
    table = np.zeros(10, np.int32)
    with pytest.raises(RuntimeError):
        axis.start_program(table, ALL, 10)
    axis.enabled = True
    with pytest.raises(ValueError):
        axis.start_program(np.zeros(0, np.int32), ALL, 10)
    with pytest.raises(ValueError):
        axis.start_program(np.zeros(PAPER.program_max_samples + 1, np.int32), ALL, 10)
    with pytest.raises(ValueError):
        axis.start_program(table, 0b1000000, 10)
    with pytest.raises(ValueError):
        axis.start_program(table, ALL, PAPER.recorder_max_samples + 1)


def test_stop_and_disable_abort() -> None:
    axis = _enabled()
    table = (np.arange(1000) * 5 * LSB).astype(np.int32)
    axis.start_program(table, ALL, 1000)
    axis.advance(100)
    axis.stop_program()
    assert axis.program_status == 3 and axis.program_position == 100
    assert axis.demand_counts == 495.0
    axis.start_program(table, ALL, 1000)
    axis.advance(10)
    axis.enabled = False
    assert axis.program_status == 3
    assert axis.recording_count == 10


# ---------------------------------------------------------------- enable, brake, fault
def test_disabled_axis_is_held_by_the_brake() -> None:
    axis = SimAxis(PAPER)  # Ma = 1 N·m > static friction 0.5 N·m
    axis.hold(5000)
    assert axis.position_counts == 0 and axis.cycle == 5000
    assert axis.current_counts == 0.0
    axis.enabled = True  # released: gravity pulls until the PID holds it
    axis.hold(25)
    assert axis.position_counts < 0
    axis.enabled = False
    p = axis.position_counts
    axis.hold(1000)
    assert axis.position_counts == p and axis.velocity_counts_s == 0.0
    assert abs(axis.current_counts) < 1e-6


def test_disabling_stops_at_once_even_without_cycles() -> None:
    """The node computes no cycles between programs: disable + enable must not carry motion."""
    axis = _enabled()
    axis.kc = 2000.0
    axis.start_program((np.arange(500) ** 2 * LSB // 10).astype(np.int32), ALL, 0)
    axis.advance(500)
    assert abs(axis.plant.w_rad_s) > 10.0 and abs(axis.current_counts) > 1000.0
    axis.enabled = False
    assert axis.plant.w_rad_s == 0.0 and axis.current_counts == 0.0
    axis.enabled = True
    p = axis.position_counts
    axis.hold(5)
    assert abs(axis.position_counts - p) <= 1


def test_gravity_compensated_enable_does_not_move() -> None:
    axis = _enabled(mf_nm=0.5)
    axis.kc = PAPER.ma_nm * PAPER.current_counts_per_a / PAPER.kt_nm_per_a
    axis.hold(2500)
    assert abs(axis.position_counts) <= 1


def test_following_error_fault() -> None:
    axis = _enabled()
    axis.kc = 2000.0
    axis.following_error_counts = 50.0
    table = (np.arange(2000) ** 2 * LSB).astype(np.int32)  # far too fast to follow
    axis.start_program(table, ALL, 2000)
    assert not axis.advance(2000)
    assert axis.fault_code == 0x8611 and axis.program_status == 3
    n = axis.recording_count
    assert 1 <= n < 2000 and axis.program_position == n
    rec = axis.recording()
    assert abs(rec[-1, 0] - rec[-1, 1]) > 50.0 and rec[-1, 3] == 0.0
    p = axis.position_counts
    axis.hold(100)
    assert axis.position_counts == p  # stopped
    with pytest.raises(RuntimeError):
        axis.start_program(table, ALL, 10)
    axis.clear_fault()
    assert axis.fault_code == 0
    axis.hold(100)
    assert axis.fault_code == 0 and abs(axis.position_counts - p) < 50


# ---------------------------------------------------------------- determinism
def _noisy_recording(seed: int | None) -> bytes:
    axis = SimAxis(NOISY, seed=seed)
    axis.enabled = True
    axis.kc = 2000.0
    table = (np.round(5000 * (1 - np.cos(np.linspace(0, 2 * np.pi, 2000)))) * LSB).astype(np.int32)
    axis.start_program(table, ALL, 2000)
    axis.advance(2000)
    return axis.recording().tobytes()


def test_determinism() -> None:
    assert _noisy_recording(7) == _noisy_recording(7)
    assert _noisy_recording(7) != _noisy_recording(8)
    assert _noisy_recording(None) == _noisy_recording(NOISY.seed)


# ---------------------------------------------------------------- fidelity
SCENARIOS = {
    "J": {"mf_nm": 0.0, "ma_nm": 0.0, "b_nms_per_rad": 0.0},
    "Mf": {"mf_nm": 0.5, "ma_nm": 0.0, "b_nms_per_rad": 0.0},
    "B": {"mf_nm": 0.0, "ma_nm": 0.0, "b_nms_per_rad": 0.02},
    "Ma": {"mf_nm": 0.0, "ma_nm": 1.0, "b_nms_per_rad": 0.0},
    "all": {},
}


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_feedforward_from_true_parameters(name: str, validation_table: np.ndarray) -> None:
    """Peak tracking error on the validation move, without and with the exact feedforward."""
    cfg = dataclasses.replace(PAPER, **SCENARIOS[name])
    without = peak_error(cfg, validation_table, {})
    with_ff = peak_error(cfg, validation_table, true_gains(cfg))
    with_lead = peak_error(cfg, validation_table, true_gains(cfg), lead=2.0)
    assert 300.0 < without < 5000.0
    assert without / with_ff > 50.0
    assert with_lead < with_ff  # the residual is mostly the current loop's lag (METHOD.md)


def test_feedforward_gains_in_other_units_give_the_same_run(validation_table: np.ndarray) -> None:
    table = validation_table[:1500]
    base = peak_error(PAPER, table, true_gains(PAPER))
    g = true_gains(PAPER)
    fs, rad = PAPER.fs_hz, 2 * math.pi / PAPER.position_counts_per_rev
    cfg = dataclasses.replace(PAPER, kaff_input="rad/s^2", kb_input="rev/s")
    other = dict(
        g, kaff=g["kaff"] / (fs**2 * rad), kb=g["kb"] / (fs / PAPER.position_counts_per_rev)
    )
    assert_allclose(peak_error(cfg, table, other), base, rtol=1e-6)
