import dataclasses
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from canfftune.config.profile import load_profile
from canfftune.drive.units import DriveUnits, Gains
from canfftune.identify.gains import feedforward_gains, paper_gains
from tests.helpers import paper_program

UNITS = DriveUnits.from_profile(load_profile("profiles/paper-axis.toml"))


def compute_gains(j: float, b: float, mf: float, ma: float, units: DriveUnits) -> Gains:
    """The drive-unit gains of an axis: SI gains, then the drive's units."""
    return units.drive_gains(feedforward_gains(j, b, mf, ma, units.kt_nm_per_a))


def test_si_gains_are_the_model_terms_per_ampere():
    g = feedforward_gains(0.001, 0.02, 0.5, 1.0, 0.5, lead_s=0.001)
    assert (g.kaff_a_per_rad_s2, g.kb_a_per_rad_s, g.kfff_a, g.kc_a) == (0.002, 0.04, 1.0, 2.0)
    assert g.lead_s == 0.001
    lead = UNITS.drive_gains(g).ff_lead
    assert lead is not None and lead.value == pytest.approx(2.5) and lead.unit == "cycles"


def test_paper_variant_reproduces_table_3():
    g = paper_gains(
        0.00101,
        0.0197,
        0.515,
        1.003,
        kt_nm_per_a=0.5,
        current_counts_per_a=1000,
        position_counts_per_rev=10000,
        fs_hz=2500,
    )
    table3 = {"kaff": 1265.6, "kfff": 1030.1, "kb": 39.5, "kc": 2006.4}
    for k, v in table3.items():
        assert g[k] == pytest.approx(v, rel=0.005), k


def test_unit_correct_paper_axis_values():
    g = compute_gains(0.001, 0.02, 0.5, 1.0, UNITS)
    assert g.kaff.value == pytest.approx(2 * math.pi * 0.001 * 1000 * 2500**2 / (0.5 * 10000))
    assert g.kb.value == pytest.approx(2 * math.pi * 0.02 * 1000 * 2500 / (0.5 * 10000))
    assert g.kfff.value == pytest.approx(1000.0)
    assert g.kc.value == pytest.approx(2000.0)
    assert g.kaff.unit == "current counts per counts/sample^2"


@pytest.mark.parametrize("acc_unit", ["counts/sample^2", "counts/s^2", "rad/s^2", "rev/s^2"])
@pytest.mark.parametrize("vel_unit", ["counts/sample", "counts/s", "rad/s", "rev/s"])
@pytest.mark.parametrize("out", ["current_counts", "A"])
def test_gains_times_drive_trajectory_reproduce_torque(acc_unit, vel_unit, out):
    sc = dataclasses.replace(UNITS, kaff_input=acc_unit, kb_input=vel_unit, gain_output=out)
    j, b, mf, ma = 0.0013, 0.017, 0.45, -0.8
    g = compute_gains(j, b, mf, ma, sc)
    traj = paper_program()
    w, acc = traj.velocity_rad_s, traj.acceleration_rad_s2
    kdp, fs = sc.position_counts_per_rev, sc.fs_hz
    rad_to_counts = kdp / (2 * math.pi)
    des_acc = {
        "counts/sample^2": acc * rad_to_counts / fs**2,
        "counts/s^2": acc * rad_to_counts,
        "rad/s^2": acc,
        "rev/s^2": acc / (2 * math.pi),
    }[acc_unit]
    des_vel = {
        "counts/sample": w * rad_to_counts / fs,
        "counts/s": w * rad_to_counts,
        "rad/s": w,
        "rev/s": w / (2 * math.pi),
    }[vel_unit]
    ff = (
        g.kaff.value * des_acc + g.kb.value * des_vel + g.kfff.value * np.sign(des_vel) + g.kc.value
    )
    per_amp = sc.current_counts_per_a if out == "current_counts" else 1.0
    expected = per_amp / sc.kt_nm_per_a * (j * acc + b * w + mf * np.sign(w) + ma)
    assert_allclose(ff, expected, rtol=1e-9, atol=1e-9 * np.max(np.abs(expected)))
