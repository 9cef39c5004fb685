"""Holding current and clipped samples (issue 14), without I/O."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from canfftune.config.profile import load_profile
from canfftune.drive.recording import Recording
from canfftune.drive.units import DriveUnits
from canfftune.errors import SafetyLimitError
from canfftune.workflow.limits import check_hold, mark_clipped

PROFILE = load_profile("profiles/paper-axis.toml")


def test_a_current_limit_below_the_holding_current_is_refused_with_the_numbers():
    lim = dataclasses.replace(PROFILE.limits, current_a=0.5)
    with pytest.raises(SafetyLimitError, match=r"needs 2\.00 A to hold.*current_a 0\.5 A"):
        check_hold(lim, 2.0, PROFILE.path)
    check_hold(dataclasses.replace(PROFILE.limits, current_a=2.5), 2.0, PROFILE.path)


def test_samples_at_the_current_limit_are_marked_invalid():
    units = DriveUnits.from_profile(PROFILE)
    amps = np.array([1.0, 7.8, 7.9, -8.0, 2.0])
    rec = Recording(2500.0, {"current_actual": units.current_counts(amps)})
    out = mark_clipped(rec, 8.0, units)
    assert out.valid is not None
    assert out.valid.tolist() == [1.0, 1.0, 0.0, 0.0, 1.0]
    assert mark_clipped(rec, 20.0, units) is rec  # nothing clipped: unchanged
