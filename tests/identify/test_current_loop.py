import dataclasses
import math

import numpy as np
import pytest

from canfftune.errors import IdentificationError
from canfftune.identify.current_loop import from_profile, identify_current_loop

FS = 2500.0


def _loop(u, tau, dead, noise_a=0.0, seed=0):
    """Exact ZOH first-order loop regulating a noisy measurement (as the simulated drive)."""
    rng = np.random.default_rng(seed)
    n = rng.normal(0.0, noise_a, u.size)
    a = math.exp(-1 / (FS * tau))
    i = np.zeros(u.size)
    for k in range(1, u.size):
        src = k - 1 - dead
        cmd = (u[src] - n[src]) if src >= 0 else 0.0
        i[k] = a * i[k - 1] + (1 - a) * cmd
    return i + n


@pytest.mark.parametrize("tau,dead", [(0.0008, 0), (0.0003, 1), (0.002, 2)])
def test_recovers_tau_and_dead_time(tau, dead):
    rng = np.random.default_rng(1)
    u = np.repeat(rng.normal(0, 5, 400), 10)
    cl = identify_current_loop(u, _loop(u, tau, dead), FS)
    assert cl.dead_cycles == dead
    assert cl.tau_s == pytest.approx(tau, rel=1e-6)
    assert cl.lead_s == pytest.approx(tau + (dead + 0.5) / FS)


def test_noise_interval_covers_truth():
    rng = np.random.default_rng(2)
    u = np.repeat(rng.normal(0, 5, 1500), 10)
    covered = 0
    for seed in range(10):
        cl = identify_current_loop(u, _loop(u, 0.0008, 0, noise_a=0.2, seed=seed), FS)
        lo, hi = cl.tau_ci95_s
        covered += lo <= 0.0008 <= hi
        assert cl.tau_s == pytest.approx(0.0008, rel=0.05)
    assert covered >= 7


def test_errors_and_profile_fallback():
    with pytest.raises(IdentificationError, match="never changes"):
        identify_current_loop(np.ones(500), np.ones(500), FS)
    with pytest.raises(IdentificationError, match="equal length"):
        identify_current_loop(np.ones(50), np.ones(50), FS)
    fb = from_profile(0.0008, FS)
    assert fb.source == "profile" and fb.lead_s == pytest.approx(0.0008 + 0.5 / FS)


def test_a_loop_is_precise_enough_for_the_lead_within_a_fiftieth_of_a_cycle():
    from canfftune.identify.current_loop import PRECISE_LEAD_CYCLES, CurrentLoop, precise

    half = PRECISE_LEAD_CYCLES / FS  # [s]
    se = half / 1.959963984540054
    tight = CurrentLoop(0.0008, 0.99 * se, 0, 0.01, FS, "identified")
    assert precise(tight) and precise(dataclasses.replace(tight, source="probe"))
    assert not precise(dataclasses.replace(tight, tau_stderr_s=1.01 * se))
    assert not precise(dataclasses.replace(tight, tau_stderr_s=math.nan))
    assert not precise(from_profile(0.0008, FS))  # a stated value is not a measurement


def test_a_loop_goes_into_trace_metadata_and_back():
    from canfftune.identify.current_loop import loop_from_metadata, loop_metadata

    rng = np.random.default_rng(3)
    u = np.repeat(rng.normal(0, 5, 400), 10)
    cl = identify_current_loop(u, _loop(u, 0.0003, 1, noise_a=0.01), FS)
    back = loop_from_metadata(loop_metadata(cl), FS)
    assert back is not None and back.source == "probe"  # identified from another recording
    assert (back.tau_s, back.tau_stderr_s, back.dead_cycles, back.rms_a) == (
        cl.tau_s,
        cl.tau_stderr_s,
        cl.dead_cycles,
        cl.rms_a,
    )
    assert back.lead_s == cl.lead_s
    assert loop_from_metadata({"drive": "x"}, FS) is None


@pytest.mark.parametrize(
    "meta,words",
    [
        ({"current_loop_tau_s": "0.0008"}, "incomplete or not numbers"),
        (
            {
                "current_loop_tau_s": "fast",
                "current_loop_tau_stderr_s": "0",
                "current_loop_dead_cycles": "0",
                "current_loop_rms_a": "0",
                "current_loop_source": "probe",
            },
            "incomplete or not numbers",
        ),
        (
            {
                "current_loop_tau_s": "-1",
                "current_loop_tau_stderr_s": "0",
                "current_loop_dead_cycles": "0.5",
                "current_loop_rms_a": "0",
                "current_loop_source": "probe",
            },
            "not one the tool identifies",
        ),
    ],
)
def test_wrong_current_loop_metadata_are_named(meta, words):
    from canfftune.identify.current_loop import loop_from_metadata

    with pytest.raises(IdentificationError, match=words):
        loop_from_metadata(meta, FS)
