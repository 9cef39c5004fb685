"""What the tool says when the probe move cannot be used."""

from __future__ import annotations

import numpy as np

from canfftune.identify.trust import MAX_INVALID_SHARE
from canfftune.workflow.probe import spoilt_probe


def test_a_recording_the_host_spoilt_is_named_as_such() -> None:
    valid = np.ones(1000)
    valid[100:160] = 0.0  # 6 % invalid
    err = spoilt_probe(valid)
    assert err is not None
    msg = str(err)
    assert "6.0 % of its samples are invalid" in msg and "cycle_hz" in msg


def test_a_few_invalid_samples_or_none_leave_it_usable() -> None:
    valid = np.ones(1000)
    valid[: int(MAX_INVALID_SHARE * 1000)] = 0.0  # at the limit
    assert spoilt_probe(valid) is None
    assert spoilt_probe(None) is None
    valid[int(MAX_INVALID_SHARE * 1000)] = 0.0  # one more
    assert spoilt_probe(valid) is not None
