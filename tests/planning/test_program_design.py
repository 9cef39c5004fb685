import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from canfftune.planning.design import design_program
from canfftune.planning.program import Segment, build_program, check_within
from canfftune.planning.scurve import MoveLimits


@given(
    travel=st.floats(20, 2000),
    v=st.floats(20, 500),
    a=st.floats(200, 20000),
    j=st.floats(1e4, 1e7),
    j_rough=st.one_of(st.none(), st.floats(1e-4, 1e-2)),
)
def test_designed_program_stays_inside_every_limit(travel, v, a, j, j_rough):
    d = design_program(
        travel,
        MoveLimits(v, a, j),
        current_a=30.0,
        kt_nm_per_a=0.5,
        rough_inertia_kgm2=j_rough,
        rough_torque_nm=1.0,
    )
    limits = MoveLimits(v, a, j)
    segs = [
        Segment(m.distance_rad, MoveLimits(m.velocity_rad_s, m.acceleration_rad_s2, m.jerk_rad_s3))
        for m in d.segments
    ]
    prog = build_program(segs, 2500.0, d.dwell_s, d.rest_s)
    assert check_within(prog, limits, 0.8 * travel) == []
    speeds = [m.velocity_rad_s for m in d.segments]
    assert speeds == sorted(speeds) and speeds[0] < 0.5 * speeds[-1]  # several speeds for B
    for m in (*d.segments, d.validation):
        assert m.velocity_rad_s <= 0.8 * v * (1 + 1e-12)
        assert m.acceleration_rad_s2 <= 0.8 * a * (1 + 1e-12)
        if j_rough is not None:
            assert (j_rough * m.acceleration_rad_s2 + 1.0) / 0.5 <= 0.8 * 30.0 * (1 + 1e-9)


def test_paper_limits_give_cruise_and_acceleration_phases():
    d = design_program(400.0, MoveLimits(250.0, 3000.0, 2e5), 25.0, 0.5, 0.0011, 1.6)
    for m in d.segments:
        cruise = (
            m.distance_rad / m.velocity_rad_s
            - m.velocity_rad_s / m.acceleration_rad_s2
            - m.acceleration_rad_s2 / m.jerk_rad_s3
        )
        assert cruise >= 0.15 - 1e-9
    assert any("current" in n for n in d.notes) or d.segments[1].acceleration_rad_s2 == 2400.0


def test_too_short_travel_refused():
    with pytest.raises(ValueError, match="too short"):
        design_program(1e-6, MoveLimits(250.0, 3000.0, 2e5), 25.0, 0.5)
    with pytest.raises(ValueError, match="cannot even hold"):
        design_program(400.0, MoveLimits(250.0, 3000.0, 2e5), 1.0, 0.5, 0.001, 5.0)


def test_profile_without_program_is_designed():
    import tomllib
    from pathlib import Path

    from canfftune.config.profile import profile_from_dict

    d = tomllib.loads(Path("profiles/paper-axis.toml").read_text())
    del d["program"]
    p = profile_from_dict(d, "x.toml")
    assert p.program.designed and len(p.program.segments) == 3
    assert max(s.distance_rad for s in p.program.segments) <= 0.8 * 400.0
    assert math.isclose(p.program.segments[-1].velocity_rad_s, 0.8 * 250.0)
