"""Safety of motion before anything moves: the peak current a move needs, from the identified
mechanics, the profile's rough ones and the probe move, the standstill and fault checks."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from canfftune.config.profile import profile_from_dict
from canfftune.errors import SafetyLimitError
from canfftune.traces.trace import read_trace
from canfftune.workflow.checks import check_current, peak_current_a, plan_programs
from tests.faults.harness import FAST, check_guarantees, run
from tests.helpers import PAPER, model_current, paper_program


def test_peak_current_is_the_model_current():
    traj = paper_program()
    i = model_current(traj, **PAPER)
    got = peak_current_a(traj, PAPER["j"], PAPER["b"], PAPER["mf"], PAPER["ma"], PAPER["kt"])
    # the model current uses sign(0) = 0 at standstill, the estimate counts Mf there too
    assert float(np.max(np.abs(i))) <= got <= float(np.max(np.abs(i))) + PAPER["mf"] / PAPER["kt"]
    assert got == pytest.approx(float(np.max(np.abs(i))), rel=0.05)


def test_check_current_names_the_move_and_the_limit():
    profile = profile_from_dict(FAST, "fast-axis.toml")
    check_current("validation move", 24.9, profile, "x")
    with pytest.raises(SafetyLimitError, match="validation move needs about 30 A .* 25 A"):
        check_current("validation move", 30.0, profile, "x")


def test_moves_over_the_current_limit_are_scaled_from_the_probe_before_they_run(tmp_path):
    d = copy.deepcopy(FAST)
    d["limits"]["current_a"] = 8.0  # the validation move needs ~12 A on this axis
    out = run(None, tmp_path, profile=profile_from_dict(d, "low-current.toml"))
    check_guarantees(out)
    assert out.ok, out.line
    traces = sorted(out.out_dir.glob("*.csv"))
    assert {"probe.csv", "trace.csv", "validation_before.csv"} <= {p.name for p in traces}
    for path in traces:  # no sample of any move drew more than the limit
        tr = read_trace(path)
        for col in ("current_a", "current_cmd_a"):
            c = tr.get(col)
            if c is not None:
                assert float(np.max(np.abs(c))) <= 8.0, (path.name, col)


@pytest.mark.parametrize("j,refused", [(0.01, True), (0.001, False)])
def test_rough_mechanics_check_the_test_program_before_motion(j, refused):
    d = copy.deepcopy(FAST)
    d["limits"]["rough_inertia_kgm2"] = j  # 10x / 1x the real axis
    d["limits"]["rough_torque_nm"] = 2.0
    profile = profile_from_dict(d, "rough.toml")
    if refused:  # 0.01 * 2000 rad/s² + 2 N·m = 22 N·m = 44 A > 25 A
        with pytest.raises(
            SafetyLimitError, match="test program needs about 4.* A .*rough inertia"
        ):
            plan_programs(profile, 0.5)
    else:
        plan_programs(profile, 0.5)
