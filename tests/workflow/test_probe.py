"""What the tool says when the probe move cannot be fitted."""

from __future__ import annotations

import numpy as np

from canfftune.errors import IdentificationError
from canfftune.workflow.probe import probe_fit_failure

FIT = IdentificationError("ill-conditioned fit (condition number 2.4e+19 > 10000): ...")


def test_a_recording_the_host_spoilt_is_named_as_such_not_the_program() -> None:
    valid = np.ones(1000)
    valid[100:160] = 0.0  # 6 % invalid
    msg = str(probe_fit_failure(FIT, valid))
    assert "6.0 % of its samples are invalid" in msg and "cycle_hz" in msg
    assert "ill-conditioned" not in msg


def test_otherwise_the_fits_own_reason() -> None:
    valid = np.ones(1000)
    valid[:5] = 0.0
    for v in (valid, None):
        assert str(probe_fit_failure(FIT, v)) == f"the probe move cannot be fitted ({FIT})"
