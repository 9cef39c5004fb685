"""The limits of motion on the CSP path (issue 14), against the free-running standard drive:
its own limits tightened for the run and restored, a load step the axis cannot carry within
the current limit stopped within a cycle, a current limit below the holding current refused
before the probe moves."""

from __future__ import annotations

import dataclasses

import pytest

from canfftune.errors import TuneFailed
from canfftune.workflow.run import Run, TuneOptions
from canfftune_sim.faults import At, FaultPlan
from canfftune_sim.hosttiming import HostTiming, Latency

from .harness import STANDARD_PROFILE, Quiet, bench, profile

LIMIT_ATTRS = ("max_current_pm", "position_min", "position_max", "max_profile_counts_s")


def _limits(sim) -> dict[str, int]:
    return {k: getattr(sim.std, k) for k in LIMIT_ATTRS}


def test_a_load_step_stops_the_stream_and_everything_goes_back(tmp_path):
    # 20 N·m against the motor's 12.5 N·m at the 25 A limit, in the test program (the hold
    # and the probe take ~620 SYNC periods, 3100 of the drive's loop cycles)
    plan = FaultPlan(load_step=At(program_cycle=8000), load_step_nm=20.0)
    with bench(profile(STANDARD_PROFILE), faults=plan) as b:
        before = _limits(b.sim)
        ui = Quiet()
        with pytest.raises(TuneFailed) as err:
            Run(b.drive, TuneOptions(out_dir=tmp_path, clock=b.clock), ui).execute()
        assert b.sim.state.name not in ("OPERATION_ENABLED", "QUICK_STOP_ACTIVE")
        assert _limits(b.sim) == before
    e = err.value
    assert e.step == "excite" and e.gains_restored, str(e)
    line = str(e)
    assert "above the run's" in line or "went beyond" in line or "0x8400" in line, line
    assert any(s.startswith("drive limits for the run: max_current 2500") for s in ui.steps)


def test_a_current_limit_below_the_holding_current_is_refused_before_the_probe(tmp_path):
    prof = profile(STANDARD_PROFILE)
    prof = dataclasses.replace(prof, limits=dataclasses.replace(prof.limits, current_a=0.5))
    with bench(prof) as b:
        ui = Quiet()
        with pytest.raises(TuneFailed) as err:
            Run(b.drive, TuneOptions(out_dir=tmp_path, clock=b.clock), ui).execute()
    assert "A to hold at standstill" in str(err.value), str(err.value)
    assert not any("probe move: streaming" in s for s in ui.steps)
    assert (tmp_path / "hold.csv").exists()


def test_a_probe_the_host_spoilt_in_every_attempt_stops_the_run_before_the_program(tmp_path):
    """A host late by more than a SYNC period at one wake in ten spoils every run of the
    probe: the loop response fitted between its gaps would size the test program wrongly, so
    the run stops there with the share and what to do, the probe's trace saved."""
    late = HostTiming(0, wake=Latency(20e-6, 0.3, ((0.1, 2.1e-3, 3.0e-3),)))
    with bench(profile(STANDARD_PROFILE), timing=late) as b:
        ui = Quiet()
        with pytest.raises(TuneFailed) as err:
            Run(b.drive, TuneOptions(out_dir=tmp_path, clock=b.clock), ui).execute()
        assert b.sim.state.name in ("READY_TO_SWITCH_ON", "SWITCH_ON_DISABLED")
    e = err.value
    assert e.step == "probe" and e.gains_restored, str(e)
    assert "of its samples are invalid" in str(e) and "cycle_hz" in str(e), str(e)
    assert any("probe move: " in s and "repeating the move (3 of 3)" in s for s in ui.steps)
    assert not any("test program: streaming" in s for s in ui.steps)
    assert (tmp_path / "probe.csv").exists()
