"""The loop response from torque to tracking error: a recording that does not start at rest."""

from __future__ import annotations

import numpy as np
from scipy import signal

from canfftune.identify.loop import fit_loop_response, starts_at_rest

FS = 2500.0
A = (1.0, -1.9, 0.9025)  # a double pole at 0.95
B = (0.0, 2e-3, 1e-3)  # the error answers a torque a sample later


def _record(initial_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """A torque [N·m] and the error [rad] the loop answers it with, plus the free response
    of a state the loop had at the first sample (the axis sagged after the enable)."""
    t = np.arange(5000) / FS
    torque = 1.0 + np.sin(2 * np.pi * 3 * t) + 0.5 * np.sin(2 * np.pi * 11 * t)
    impulse = np.zeros(t.size)
    impulse[0] = 1.0
    free = signal.lfilter([1.0], A, impulse)
    return torque, signal.lfilter(B, A, torque) + initial_rad * free


def test_a_recording_at_rest_is_fitted_from_rest():
    torque, e = _record(0.0)
    assert starts_at_rest(e)
    resp = fit_loop_response(torque, e, FS)
    assert resp.sim_r2 > 0.9999


def test_a_recording_that_starts_off_rest_gets_its_first_state_fitted_free():
    """A vertical axis that sagged 0.13 rad between the enable and the start of the recording
    (two axes sharing a bus, the start's SDO delayed): fitted as if from rest, the sag's decay
    is put on the torque, and the identification refused for loop_response 0.972-0.987."""
    torque, e = _record(0.13)
    assert not starts_at_rest(e)
    resp = fit_loop_response(torque, e, FS)
    assert resp.sim_r2 > 0.9999
    # the torque's share is the loop's, not the sag's
    clean = signal.lfilter(B, A, torque)
    assert np.max(np.abs(resp.apply(torque) - clean)) < 1e-3 * np.max(np.abs(clean))
