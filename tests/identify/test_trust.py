"""The checks on an identification: no false alarm on clean recordings (50 seeded noisy runs of
a short program on the simulated axis), the faults they are there for, the ``valid`` column and
the velocity conventions of a trace."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from canfftune.config.profile import load_profile
from canfftune.drive.recording import Recording, to_trace
from canfftune.drive.units import DriveUnits
from canfftune.errors import IdentificationError
from canfftune.identify.trust import Check, capture_checks, failures, provable, trusted
from canfftune.planning.program import Segment, build_program
from canfftune.planning.scurve import MoveLimits
from canfftune.traces.trace import make_trace
from canfftune.workflow.analysis import fit_settings, identify_trace, trace_velocity
from canfftune.workflow.moves import IDENT_CHANNELS
from canfftune_sim.axis import SimAxis
from canfftune_sim.config import sim_config_from_dict

PROFILE = load_profile("profiles/paper-axis.toml")
FS = 1000.0  # a fast axis: the paper's at 1 kHz (the fault harness' axis)
UNITS = dataclasses.replace(DriveUnits.from_profile(PROFILE), fs_hz=FS, velocity_delay_s=0.5 / FS)
SETTINGS = fit_settings(PROFILE)
KT = PROFILE.scaling.kt_nm_per_a
PROGRAM = build_program(
    [
        Segment(2 * 2 * math.pi, MoveLimits(50.0, 1000.0, 50000.0)),
        Segment(5 * 2 * math.pi, MoveLimits(120.0, 2000.0, 100000.0)),
    ],
    FS,
    dwell_s=0.05,
    rest_s=0.1,
)
CHANNELS = IDENT_CHANNELS  # the recorder's bit order: the simulated axis records all five
TRUE = (0.001, 0.02, 0.5, 1.0)


def recording(seed: int, noise_a: float = 0.2, quantise: bool = True) -> Recording:
    """The short program on a freshly enabled simulated axis (2 % current noise, quantised
    encoder by default), no feedforward."""
    cfg = sim_config_from_dict(
        {"sim": {"fs_hz": FS, "current_noise_a": noise_a, "quantise_encoder": quantise}}
    )
    ax = SimAxis(cfg, seed=seed)
    ax.enabled = True
    lsb = cfg.position_counts_per_rev / (2 * math.pi) * cfg.program_lsb_per_count
    table = np.rint(PROGRAM.position_rad * lsb).astype(np.int32)
    ax.start_program(table, 0x1F, table.size)
    while ax.advance(1000):
        pass
    rec = ax.recording().astype(np.float64)
    return Recording(FS, {c: rec[:, k] for k, c in enumerate(CHANNELS)})


def identify(trace):
    return identify_trace(trace, KT, SETTINGS, UNITS, PROFILE.limits)


def test_fifty_clean_noisy_recordings_raise_no_false_alarm():
    alarms = []
    worst: dict[str, float] = {}
    for seed in range(50):
        out = identify(to_trace(recording(seed), UNITS, {}))
        if not out.trusted:
            alarms.append((seed, failures(out.checks)))
        for c in out.checks:
            use = c.value / c.limit if c.kind == "max" else c.limit / c.value
            worst[c.name] = max(worst.get(c.name, 0.0), use)
    assert not alarms, alarms
    # and not by a hair: every check keeps a margin on clean data
    assert max(worst.values()) < 0.8, worst


@pytest.fixture(scope="module")
def clean():
    return to_trace(recording(7, noise_a=0.0, quantise=False), UNITS, {})


def _fast(trace) -> int:
    return int(np.argmax(np.abs(PROGRAM.acceleration_rad_s2 * PROGRAM.velocity_rad_s)))


def _with(trace, **cols):
    return make_trace({**trace.columns, **cols}, trace.metadata)


def test_swapped_samples_are_physically_impossible(clean):
    k = _fast(clean)
    cols = {}
    for n, v in clean.columns.items():
        if n != "t_s":
            v = v.copy()
            v[k], v[k + 1] = v[k + 1], v[k]
            cols[n] = v
    out = identify(_with(clean, **cols))
    assert not out.trusted and "acceleration" in failures(out.checks)


def test_a_current_sample_from_elsewhere_is_an_impossible_step(clean):
    i = clean.columns["current_a"].copy()
    k = _fast(clean)
    i[k] = -i[k]  # a sign flip: no current loop moves that far in one cycle
    out = identify(_with(clean, current_a=i))
    assert any(c.name == "current_step" and not c.passed for c in out.checks), out.checks


def test_the_samples_beside_an_invalid_stretch_are_no_impossible_acceleration(clean):
    # the host stalled at full speed and the axis braked to rest on the held demand while the
    # samples were invalid: the velocity from position bridges the stretch with a straight
    # line, so the valid samples next to it get a velocity from the bridge (a central
    # difference), whose own difference is no acceleration the axis had
    v = clean.columns["velocity_rad_s"]
    k = int(np.argmax(v))  # the fastest sample of an outward move
    end = k + int(np.argmax(v[k:] < 1.0))  # that move at rest
    assert end - k > 10
    valid = np.ones(len(clean))
    valid[k:end] = 0.0
    out = identify(_with(clean, valid=valid))
    acc = next(c for c in out.checks if c.name == "acceleration")
    assert acc.passed, acc


def test_invalid_samples_are_left_out_and_counted(clean):
    base = identify(clean)
    valid = np.ones(len(clean))
    k = _fast(clean)
    valid[k : k + 10] = 0.0
    cols = {n: np.where(valid == 1.0, v, np.nan) for n, v in clean.columns.items() if n != "t_s"}
    out = identify(_with(clean, **cols, valid=valid))
    assert out.trusted, failures(out.checks)
    for a, b in zip(out.ident.estimates, base.ident.estimates, strict=True):
        assert a.value == pytest.approx(b.value, rel=2e-3)
    assert out.ident.samples_used < base.ident.samples_used
    share = next(c for c in out.checks if c.name == "invalid_share")
    assert share.value == pytest.approx(100 * 10 / len(clean))
    # a bridge is a straight line where the axis may have stopped: two cutoff periods either
    # side stay out of the fit
    reach = 2 * math.ceil(FS / out.ident.cutoff_hz)
    assert not out.fit.keep[k - reach : k + 10 + reach].any()
    valid[: len(clean) // 20] = 0.0  # 5 %: too many made-up samples to trust
    out = identify(_with(clean, valid=valid))
    assert not out.trusted and "invalid_share" in failures(out.checks)


def test_a_capture_slower_than_the_loop_leaves_j_to_a_proof(clean):
    """The J checks of a capture at every loop cycle must pass; of one slower than the loop
    (its ripple aliased onto J) they may be proven on the axis instead: ``proof`` set, and
    ``provable`` true only while no other check failed."""
    at_loop = identify(clean)
    fast_loop = dataclasses.replace(UNITS, fs_hz=5 * FS)
    slower = identify_trace(clean, KT, SETTINGS, fast_loop, PROFILE.limits)
    j = {c.name: c for c in at_loop.checks if c.name.startswith("j_")}
    assert set(j) == {"j_phases", "j_segments"} and not any(c.proof for c in j.values())
    assert all(c.proof for c in slower.checks if c.name.startswith("j_"))
    json.dumps([c.as_dict() for c in slower.checks])  # plain JSON types
    assert not any(c.proof for c in slower.checks if not c.name.startswith("j_"))
    # the slower capture's aliased ripple gets the jerk regressor (identify.fit)
    assert slower.ident.jerk_term is not None and at_loop.ident.jerk_term is None
    failed = Check("j_phases", 3.2, 2.0, False, "%", proof=True)
    other = Check("residual", 1.0, 0.3, False, "N·m")
    assert provable([failed]) and not provable([failed, other]) and not trusted([failed])


def test_capture_rate_against_the_cutoff_and_the_loop():
    ok = capture_checks(500.0, 88.0, 2500.0, 0, 1000)
    assert trusted(ok) and {c.name for c in ok} == {
        "invalid_share",
        "capture_vs_cutoff",
        "capture_vs_loop",
    }
    assert not trusted(capture_checks(250.0, 88.0, 2500.0, 0, 1000))  # below 3x the cutoff
    assert not trusted(capture_checks(1000.0, 88.0, 2500.0, 0, 1000))  # 2.5 loop cycles
    assert not trusted(capture_checks(5000.0, 88.0, 2500.0, 0, 1000))  # faster than the loop
    assert not trusted(capture_checks(200.0, 50.0, 2500.0, 0, 1000))  # 12.5 > 10 cycles
    assert len(capture_checks(500.0, 88.0, None, 0, 1000)) == 2  # loop rate unknown


def test_a_check_says_what_failed_with_the_numbers():
    c = Check("j_phases", 3.21, 2.0, False, "%")
    assert c.text() == "j_phases 3.21 % > 2 %"
    assert Check("capture_vs_cutoff", 2.5, 3.0, False, "", "min").text() == (
        "capture_vs_cutoff 2.5 < 3"
    )
    assert set(c.as_dict()) >= {"name", "value", "limit", "passed"}


# --- the velocity of a trace ------------------------------------------------------------------
def _backward_only(clean, metadata):
    """The trace a drive gives that reports the backward difference and no position."""
    x = clean.columns["position_rad"]
    v = np.concatenate([[0.0], np.diff(x)]) * FS
    cols = {k: c for k, c in clean.columns.items() if k not in ("position_rad", "velocity_rad_s")}
    return make_trace({**cols, "velocity_rad_s": v}, metadata)


def test_the_velocity_comes_from_the_position_by_a_central_difference(clean):
    v, source = trace_velocity(clean)
    assert source == "position"
    x = clean.columns["position_rad"]
    np.testing.assert_allclose(v[1:-1], (x[2:] - x[:-2]) * FS / 2)


def test_a_backward_velocity_column_is_half_a_sample_late(clean):
    """On a noise-free trace: about B*T/(2J) = 0.1 % on J at 1 kHz unless the metadata say so."""
    ref = identify(clean).ident.j_kgm2.value
    late = identify(_backward_only(clean, {})).ident.j_kgm2.value
    said = _backward_only(clean, {"velocity": "backward"})
    assert trace_velocity(said)[1] == "column, re-timed"
    retimed = identify(said).ident.j_kgm2.value
    assert abs(late / ref - 1) > 5e-4
    assert retimed == pytest.approx(ref, rel=1e-4)
    for value, truth in zip(identify(clean).ident.values().values(), TRUE, strict=True):
        assert value == pytest.approx(truth, rel=2e-3)  # a short program at 1 kHz


def test_a_fit_the_invalid_samples_starved_names_them_first(clean):
    """Where so many samples are invalid that the fit has too few left, the one line says so
    first: the fit's own advice (a longer or faster program) would not help."""
    valid = np.ones(len(clean))
    valid[::2] = 0.0  # every other sample: what is left moves too little apart from guards
    with pytest.raises(IdentificationError) as err:
        identify(_with(clean, valid=valid))
    msg = str(err.value)
    assert msg.startswith("the trace cannot be fitted: 50.0 % of its samples are invalid"), msg
    assert "lower cycle rate" in msg and "(the fit: " in msg, msg
