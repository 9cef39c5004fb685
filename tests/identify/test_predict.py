"""The current bound of a planned move from rough mechanics: above the model current, by the
margin and the uncertainty."""

from __future__ import annotations

import numpy as np
import pytest

from canfftune.identify.fit import Estimate, Identification
from canfftune.identify.predict import (
    MARGIN,
    dynamic_torque_peak_nm,
    peak_current_bound_a,
)
from tests.helpers import PAPER, model_current, paper_program


def ident(se: float = 0.0) -> Identification:
    vals = (PAPER["j"], PAPER["b"], PAPER["mf"], PAPER["ma"])
    j, b, mf, ma = (Estimate(v, se * abs(v)) for v in vals)
    return Identification(j, b, mf, ma, 1.0, 0.0, 1.0, 1000, 0, "measured", 88.0, 2500.0)


def test_bound_is_the_model_peak_plus_the_margin_without_uncertainty():
    traj = paper_program()
    peak = float(np.max(np.abs(model_current(traj, **PAPER))))
    got = peak_current_bound_a(traj.velocity_rad_s, traj.acceleration_rad_s2, ident(), PAPER["kt"])
    assert peak * (1 + MARGIN) <= got <= (peak + PAPER["mf"] / PAPER["kt"]) * (1 + MARGIN)


def test_uncertainty_widens_the_bound():
    traj = paper_program()
    w, a = traj.velocity_rad_s, traj.acceleration_rad_s2
    assert peak_current_bound_a(w, a, ident(0.05), 0.5) > peak_current_bound_a(w, a, ident(), 0.5)


def test_dynamic_torque_is_inertia_and_viscous_only():
    w, a = np.array([0.0, 10.0, -10.0]), np.array([100.0, 0.0, 0.0])
    assert dynamic_torque_peak_nm(w, a, ident()) == pytest.approx(max(0.1, 0.2))
