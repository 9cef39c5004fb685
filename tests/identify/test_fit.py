from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_allclose

from canfftune.errors import IdentificationError
from canfftune.identify.fit import FitSettings, fit_axis
from canfftune.identify.signals import current_loop_model, derivative, keep_mask
from tests.helpers import FS, PAPER, model_current, paper_program, smooth_velocity

TRUE = np.array([PAPER["j"], PAPER["b"], PAPER["mf"], PAPER["ma"]])


def _values(ident):
    return np.array([e.value for e in ident.estimates])


def test_exact_model_data_recovered_to_1e6():
    w, a = smooth_velocity()
    i = (PAPER["j"] * a + PAPER["b"] * w + PAPER["mf"] * np.sign(w) + PAPER["ma"]) / PAPER["kt"]
    ident, data = fit_axis(FS, w, PAPER["kt"], current_a=i, settings=FitSettings(guard_s=0.05))
    assert_allclose(_values(ident), TRUE, rtol=1e-6)
    assert ident.current == "measured"
    assert ident.r2 > 0.999999
    assert ident.samples_used + ident.samples_excluded == w.size
    assert data.keep.sum() == ident.samples_used


def test_exact_scurve_data_recovered():
    # jerk switches between samples: sampled acceleration and sampled velocity disagree at the
    # 1e-5 level there, whatever the derivative; the paper program still comes out within 1e-5
    traj = paper_program()
    i = model_current(traj, **PAPER)
    ident, _ = fit_axis(
        FS, traj.velocity_rad_s, PAPER["kt"], current_a=i, settings=FitSettings(guard_s=0.05)
    )
    assert_allclose(_values(ident), TRUE, rtol=1e-5)


@pytest.mark.parametrize(
    "j,b,mf,ma", [(0.01, 0.1, 2.0, -5.0), (2e-4, 0.0, 0.05, 0.0), (0.05, 0.5, 0.0, 3.0)]
)
def test_other_axes_exact(j, b, mf, ma):
    w, a = smooth_velocity(seed=3)
    i = (j * a + b * w + mf * np.sign(w) + ma) / 1.2
    ident, _ = fit_axis(FS, w, 1.2, current_a=i, settings=FitSettings(guard_s=0.05))
    assert_allclose(_values(ident), [j, b, mf, ma], rtol=1e-6, atol=1e-9)


def test_command_through_current_loop_model_removes_lag_bias():
    traj = paper_program()
    i = model_current(traj, **PAPER)
    tau = 0.0008
    # a command whose first-order-loop response is exactly the torque-producing current
    a = np.exp(-1 / (FS * tau))
    cmd = np.empty_like(i)
    cmd[:-1] = (i[1:] - a * i[:-1]) / (1 - a)
    cmd[-1] = i[-1]
    assert_allclose(current_loop_model(cmd, FS, tau)[1:], i[1:], rtol=1e-9, atol=1e-9)
    ident, _ = fit_axis(
        FS,
        traj.velocity_rad_s,
        PAPER["kt"],
        current_cmd_a=cmd,
        settings=FitSettings(guard_s=0.05, current_loop_tau_s=tau),
    )
    assert ident.current == "command-model"
    assert_allclose(_values(ident), TRUE, rtol=1e-5)
    # the raw command (no model) is biased on J by roughly tau*B/J
    raw, _ = fit_axis(
        FS,
        traj.velocity_rad_s,
        PAPER["kt"],
        current_cmd_a=cmd,
        settings=FitSettings(guard_s=0.05, current_loop_tau_s=0.0),
    )
    assert abs(raw.j_kgm2.value / PAPER["j"] - 1) > 0.01


def test_measured_current_preferred_over_command():
    traj = paper_program()
    i = model_current(traj, **PAPER)
    ident, _ = fit_axis(
        FS,
        traj.velocity_rad_s,
        PAPER["kt"],
        current_a=i,
        current_cmd_a=np.zeros_like(i),
        settings=FitSettings(guard_s=0.05),
    )
    assert ident.current == "measured"
    with pytest.raises(IdentificationError, match="no measured current"):
        fit_axis(
            FS,
            traj.velocity_rad_s,
            PAPER["kt"],
            current_cmd_a=i,
            settings=FitSettings(current="measured"),
        )


def test_noise_gives_honest_intervals():
    rng = np.random.default_rng(7)
    traj = paper_program()
    i = model_current(traj, **PAPER)
    covered = 0
    runs = 20
    for _ in range(runs):
        noisy = i + rng.normal(0, 0.2, i.size)
        ident, _ = fit_axis(
            FS,
            traj.velocity_rad_s,
            PAPER["kt"],
            current_a=noisy,
            settings=FitSettings(guard_s=0.05),
        )
        lo, hi = ident.j_kgm2.ci95
        covered += lo <= PAPER["j"] <= hi
        z = (_values(ident) - TRUE) / [e.stderr for e in ident.estimates]
        assert np.all(np.abs(z) < 5), z
    assert covered >= 15  # ~95 % expected; batch means are approximate


def test_derivative_and_mask():
    t = np.arange(1000) / FS
    x = np.sin(2 * np.pi * 20 * t)
    d = derivative(x, 1 / FS)
    assert_allclose(d[2:-2], 2 * np.pi * 20 * np.cos(2 * np.pi * 20 * t[2:-2]), atol=0.01)
    speed = np.ones(100)
    speed[50] = 0.0
    keep = keep_mask(speed, 0.5, 3)
    assert not keep[47:54].any() and keep[:47].all() and keep[54:].all()


def _err(**kw):
    traj = paper_program()
    i = model_current(traj, **PAPER)
    args = {
        "fs_hz": FS,
        "velocity_rad_s": traj.velocity_rad_s,
        "kt_nm_per_a": PAPER["kt"],
        "current_a": i,
    }
    args.update(kw)
    with pytest.raises(IdentificationError) as exc:
        fit_axis(**args)
    return str(exc.value)


def test_error_no_reversal():
    traj = paper_program()
    w = np.abs(traj.velocity_rad_s)
    assert "no reversal" in _err(velocity_rad_s=w, current_a=model_current(traj, **PAPER))


def test_error_nan_and_too_few():
    traj = paper_program()
    i = model_current(traj, **PAPER)
    i[100] = np.nan
    assert "NaN" in _err(current_a=i)
    assert "samples" in _err(velocity_rad_s=np.ones(50), current_a=np.ones(50))


def test_error_too_slow_and_negative_j():
    assert "faster than" in _err(settings=FitSettings(min_speed_rad_s=1e4))
    traj = paper_program()
    assert "implausible inertia" in _err(current_a=-model_current(traj, **PAPER))


def test_error_no_constant_velocity():
    t = np.arange(int(2 * FS)) / FS
    w = 100 * np.sin(2 * np.pi * 2 * t)
    a = 100 * 2 * np.pi * 2 * np.cos(2 * np.pi * 2 * t)
    i = (PAPER["j"] * a + PAPER["b"] * w + PAPER["mf"] * np.sign(w) + PAPER["ma"]) / PAPER["kt"]
    assert "constant-velocity" in _err(velocity_rad_s=w, current_a=i)


def test_rough_fit_with_nothing_valid_says_so():
    # the probe's rough fit skips the excitation check; with every moving sample invalid (a
    # host that missed its SYNCs) it must say what is missing, not fail inside the solve
    valid = (paper_program().velocity_rad_s == 0).astype(float)
    err = _err(valid=valid, settings=FitSettings(rough=True))
    assert "only 0 samples are left to fit" in err


def test_a_jerk_term_aliased_into_the_current_is_taken_by_its_own_regressor():
    """A capture slower than the drive's loop sees a current term proportional to the jerk (the
    interpolation ripple at one phase): without the jerk regressor it leaks into the friction
    (the kept samples cut the jerk phases at the starts); with it, the mechanics come out."""
    fs = 250.0
    traj = paper_program(fs)
    jerk = np.gradient(traj.acceleration_rad_s2, 1.0 / fs)
    kappa = -1e-6  # N·m per rad/s³: what the 250 Hz standard drive's capture shows
    i = model_current(traj, **PAPER) + kappa * jerk / PAPER["kt"]
    s = FitSettings(cutoff_hz=fs / 3)
    # at 250 Hz the sampled S-curve alone leaves ~0.07 % on Mf: the reference is its fit
    clean, _ = fit_axis(
        fs, traj.velocity_rad_s, PAPER["kt"], current_a=model_current(traj, **PAPER), settings=s
    )
    plain, plain_data = fit_axis(fs, traj.velocity_rad_s, PAPER["kt"], current_a=i, settings=s)
    assert plain.jerk_term is None
    assert abs(_values(plain)[2] / _values(clean)[2] - 1) > 4e-3  # Mf off by more than 0.4 %
    with_jerk, data = fit_axis(
        fs, traj.velocity_rad_s, PAPER["kt"], current_a=i, settings=replace(s, jerk_term=True)
    )
    assert with_jerk.jerk_term is not None
    assert with_jerk.jerk_term.value == pytest.approx(kappa, rel=0.05)
    assert_allclose(_values(with_jerk)[1:], _values(clean)[1:], rtol=1e-4)

    # the model the checks see carries the jerk term: it explains the aliased current
    def rms(d):
        return float(np.sqrt(np.mean((d.torque_nm - d.model_nm)[d.keep] ** 2)))

    assert rms(data) < 0.5 * rms(plain_data)
