"""The drive's position controller at Fs: parallel PID + feedforward (docs/drive-interface.md).

Drive units throughout: position in encoder counts, current in current-sensor counts.

PID on the position error ``e[k] = p_des[k] - p_act[k]`` [counts], no derivative filter::

    I[k]   = I[k-1] + e[k]/Fs                       [count·s]   (includes the current error)
    D[k]   = (e[k] - e[k-1]) * Fs                   [counts/s]  (backward difference)
    pid[k] = Kp*e[k] + Ki*I[k] + Kd*D[k]            [current counts]

(``I`` including ``e[k]`` is the variant that reproduces METHOD.md's step response, 1.99 %
overshoot; with ``I[k-1]`` it would be 1.98 %.) No anti-windup: the integrator keeps running
while the command is saturated.

Feedforward from the demand table, central differences with the ends held constant::

    DesVel[k] = (p[k+1] - p[k-1]) / 2               [counts/sample]
    DesAcc[k] = p[k+1] - 2 p[k] + p[k-1]            [counts/sample^2]
    ff[k]     = Kaff*A + KB*V + Kfff*sign(V) + Kc   [current counts]

``A`` and ``V`` are ``DesAcc`` / ``DesVel`` converted to ``[sim] kaff_input`` / ``kb_input`` and
evaluated ``ff_lead_cycles`` ahead on the table (fractional leads by linear interpolation;
past the end the table is held, so ``A = V = 0``). ``sign(0) = 0``.

The command ``u = pid + ff`` is saturated at +-``current_limit_counts``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from .config import SimConfig


def demand_derivatives(
    p_counts: npt.ArrayLike,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Central differences of a demand table, ends held constant.

    Returns ``(DesVel [counts/sample], DesAcc [counts/sample^2])``, same length as the table.
    """
    p = np.asarray(p_counts, dtype=np.float64)
    if p.size == 0:
        return np.zeros(0), np.zeros(0)
    padded = np.concatenate(([p[0]], p, [p[-1]]))
    vel = 0.5 * (padded[2:] - padded[:-2])
    acc = padded[2:] - 2.0 * padded[1:-1] + padded[:-2]
    return vel, acc


def unit_factors(config: SimConfig) -> tuple[float, float]:
    """Factors from counts/sample^2 to ``kaff_input`` and from counts/sample to ``kb_input``."""
    fs = config.fs_hz
    per_rev = float(config.position_counts_per_rev)
    acc = {
        "counts/sample^2": 1.0,
        "counts/s^2": fs * fs,
        "rad/s^2": fs * fs * 2.0 * math.pi / per_rev,
        "rev/s^2": fs * fs / per_rev,
    }[config.kaff_input]
    vel = {
        "counts/sample": 1.0,
        "counts/s": fs,
        "rad/s": fs * 2.0 * math.pi / per_rev,
        "rev/s": fs / per_rev,
    }[config.kb_input]
    return acc, vel


def feedforward_inputs(
    p_counts: npt.ArrayLike, config: SimConfig, lead_cycles: float = 0.0
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The feedforward's inputs per table entry: ``(A, V, sign(V))`` in the drive's units.

    ``A`` in ``kaff_input``, ``V`` in ``kb_input``, both ``lead_cycles`` ahead on the table.
    """
    vel, acc = demand_derivatives(p_counts)
    n = vel.size
    if lead_cycles < 0.0 or not math.isfinite(lead_cycles):
        raise ValueError(f"ff lead (={lead_cycles!r}) must be a finite number >= 0 cycles")
    if lead_cycles > 0.0 and n > 0:
        # entry n (and beyond) is the held table: DesVel = DesAcc = 0 there
        xp = np.arange(n + 1, dtype=np.float64)
        x = xp[:-1] + lead_cycles
        vel = np.interp(x, xp, np.append(vel, 0.0), right=0.0)
        acc = np.interp(x, xp, np.append(acc, 0.0), right=0.0)
    fa, fv = unit_factors(config)
    return acc * fa, vel * fv, np.sign(vel)


class Controller:
    """PID + feedforward of one drive; gains and limits are plain mutable attributes.

    Attributes (drive units)
    ------------------------
    kp : current counts per count
    ki : current counts per count·s
    kd : current counts per count/s
    kaff : current counts per ``kaff_input`` unit
    kb : current counts per ``kb_input`` unit
    kfff, kc : current counts
    ff_lead_cycles : cycles ahead on the table (>= 0)
    current_limit_counts : command saturation [current counts]
    following_error_counts : largest |e| before the fault [counts]
    integral : I[k], the error integral [count·s]
    e_prev : e[k-1] [counts]
    """

    def __init__(self, config: SimConfig) -> None:
        self.config = config
        self.fs_hz = config.fs_hz
        self.kp = config.kp
        self.ki = config.ki_per_s
        self.kd = config.kd_s
        self.kaff = 0.0
        self.kb = 0.0
        self.kfff = 0.0
        self.kc = 0.0
        self.ff_lead_cycles = 0.0
        self.current_limit_counts = config.current_limit_a * config.current_counts_per_a
        self.following_error_counts = config.following_error_counts
        self.integral = 0.0
        self.e_prev = 0.0

    def reset(self, e_prev: float = 0.0) -> None:
        """Clear the integrator; ``e_prev`` seeds the derivative (no kick when it equals e)."""
        self.integral = 0.0
        self.e_prev = e_prev

    def command(self, e: float, ff: float) -> float:
        """One cycle: PID of the error ``e`` [counts] plus ``ff``, saturated [current counts]."""
        fs = self.fs_hz
        self.integral += e / fs
        u = self.kp * e + self.ki * self.integral + self.kd * (e - self.e_prev) * fs + ff
        self.e_prev = e
        lim = self.current_limit_counts
        if u > lim:
            return lim
        if u < -lim:
            return -lim
        return u

    def following_error_exceeded(self, e: float) -> bool:
        """True if ``|e|`` exceeds the following-error window."""
        return abs(e) > self.following_error_counts

    def feedforward(self, p_counts: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Feedforward per table entry [current counts] with the present gains and lead."""
        a, v, s = feedforward_inputs(p_counts, self.config, self.ff_lead_cycles)
        return self.kaff * a + self.kb * v + self.kfff * s + self.kc


class ControllerGain:
    """A mutable float attribute of an owner's ``_ctrl`` (:class:`Controller`): one source of
    truth for a gain the owner exposes; non-finite values raise :class:`ValueError`."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, obj: Any, owner: type) -> float:
        if obj is None:
            raise AttributeError(self.name)
        return float(getattr(obj._ctrl, self.name))

    def __set__(self, obj: Any, value: float) -> None:
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"{self.name} (={value!r}) must be finite")
        setattr(obj._ctrl, self.name, value)
