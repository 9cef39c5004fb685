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
