"""QR least squares with batch-means standard errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from canfftune.identify.lsq import solve_qr


def test_an_exact_system_is_solved_with_zero_residual():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(400, 3))
    x = np.array([2.0, -1.0, 0.5])
    sol = solve_qr(a, a @ x, block=10)
    np.testing.assert_allclose(sol.x, x, rtol=1e-12)
    assert sol.rss == pytest.approx(0.0, abs=1e-20) and sol.r2 == pytest.approx(1.0)
    assert 1.0 <= sol.cond < 2.0  # near-orthogonal columns


def test_the_standard_errors_cover_white_noise_and_a_dependent_column_is_inf():
    rng = np.random.default_rng(1)
    a = np.column_stack([rng.normal(size=4000), np.ones(4000)])
    b = a @ np.array([1.0, 3.0]) + rng.normal(0.0, 0.5, 4000)
    sol = solve_qr(a, b, block=20)
    assert sol.se[1] == pytest.approx(0.5 / math.sqrt(4000), rel=0.3)
    assert np.all(np.abs(sol.x - [1.0, 3.0]) < 4 * sol.se)
    dep = np.column_stack([a[:, 0], 2 * a[:, 0]])
    assert math.isinf(solve_qr(dep, b, block=20).cond) or solve_qr(dep, b, block=20).cond > 1e12
