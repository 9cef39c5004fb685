"""The drive's own limits during a run on the table path (issue 14): tightened from [limits]
for the run and restored after it whatever happens; a load step the axis cannot carry within
the current limit stops the run at the step it happened in."""

from __future__ import annotations

from typing import Any

from canfftune_sim.faults import At

from .harness import check_guarantees, plan, run

#: the simulated drive's limits before any run (sim/standard.py defaults of the paper axis)
FACTORY = {
    "max_current_pm": 3000,
    "position_min": -(2**31),
    "position_max": 2**31 - 1,
    "max_profile_counts_s": 666667,
    "max_motor_rpm": 4000,
}


def _spy(writes: list[tuple[str, Any]]):
    def patch(drive, _run):
        write = drive.write

        def spy(name, value, *args, **kw):
            writes.append((name, value))
            return write(name, value, *args, **kw)

        drive.write = spy

    return patch


def _limits(sim) -> dict[str, int]:
    return {k: getattr(sim.std, k) for k in FACTORY}


def test_limits_are_tightened_for_the_run_and_restored(tmp_path):
    writes: list[tuple[str, Any]] = []
    out = run(None, tmp_path, patch=_spy(writes))
    check_guarantees(out)
    assert out.ok, out.line
    written = dict(writes)
    assert written["max_current"] == 2500  # 25 A of the 10 A rated current
    assert 0 < written["position_limit_max"] - written["position_limit_min"] < 2**31
    assert written["max_motor_speed"] < 4000
    assert _limits(out.sim) == FACTORY
    assert out.sim.axis.following_error_counts == 100000


def test_a_load_step_beyond_the_current_limit_stops_the_test_program(tmp_path):
    # 20 N·m against the motor's 12.5 N·m at the 25 A limit: the axis cannot follow
    out = run(plan(load_step=At(program_cycle=1500), load_step_nm=20.0), tmp_path)
    check_guarantees(out, "load step of 20 N·m in the test program")
    assert not out.ok and out.step == "excite", out.line
    # stopped by a guard of the run (the drive's, set from [limits], or the tool's), named
    assert "went beyond the drive's" in out.line or "above the run's" in out.line, out.line
    assert out.injected["load step"] == 1
    assert _limits(out.sim) == FACTORY
