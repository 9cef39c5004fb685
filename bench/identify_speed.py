"""Filter + fit time of the identification for 10k, 100k and 1M samples, against a bare
baseline in the same process (prints a table).

The baseline is the least any identification of this kind does: the three columns current,
velocity and sign of velocity through one ``sosfiltfilt``, a gradient, the low-speed mask and
one economic QR solve. Target: the tool's ``fit_axis`` (which also checks its inputs and the
excitation, filters the sign of the *filtered* velocity, keeps a guard band around standstill,
and computes the batch-means standard errors and the fit diagnostics) within 1.2x of it for 1M
samples, median of 5. Data: the paper program repeated to length, model-equation current plus
2 % noise (seeded).
"""

from __future__ import annotations

import functools
import math
import statistics
import time
from collections.abc import Callable

import numpy as np
from scipy import linalg, signal

from canfftune.identify.fit import FitSettings, fit_axis
from canfftune.planning.program import Segment, build_program
from canfftune.planning.scurve import MoveLimits

FS = 2500.0


def data(n: int) -> tuple[np.ndarray, np.ndarray]:
    segs = [
        Segment(5 * 2 * math.pi, MoveLimits(50.0, 1000.0, 50000.0)),
        Segment(15 * 2 * math.pi, MoveLimits(120.0, 2000.0, 100000.0)),
        Segment(30 * 2 * math.pi, MoveLimits(200.0, 1000.0, 50000.0)),
    ]
    prog = build_program(segs, FS, 0.05, 0.1)
    reps = math.ceil(n / prog.velocity_rad_s.size)
    w = np.tile(prog.velocity_rad_s, reps)[:n]
    a = np.tile(prog.acceleration_rad_s2, reps)[:n]
    i = (0.001 * a + 0.02 * w + 0.5 * np.sign(w) + 1.0) / 0.5
    return w, i + np.random.default_rng(1).normal(0.0, 0.2, n)


def baseline(w: np.ndarray, i: np.ndarray, s: FitSettings) -> np.ndarray:
    """The bare identification (module docstring): J, B, Mf, Ma."""
    sos = signal.butter(s.filter_order, s.cutoff_hz, fs=FS, output="sos")
    cur, vel, sign = signal.sosfiltfilt(sos, np.vstack([0.5 * i, w, np.sign(w)]), axis=-1)
    acc = np.gradient(vel, 1.0 / FS)
    keep = np.abs(vel) >= s.min_speed_rad_s
    a = np.column_stack([acc[keep], vel[keep], sign[keep], np.ones(int(keep.sum()))])
    q, r = linalg.qr(a, mode="economic", check_finite=False)
    return np.asarray(linalg.solve_triangular(r, q.T @ cur[keep], check_finite=False))


def medians(fns: list[Callable[[], object]], runs: int = 5) -> list[float]:
    """Median wall time [s] of ``runs`` calls of each of ``fns``, the calls interleaved (a
    machine whose load changes slows them alike)."""
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(runs):
        for fn, ts in zip(fns, times, strict=True):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
    return [statistics.median(ts) for ts in times]


def main() -> None:
    s = FitSettings()
    print(f"{'samples':>10} {'fit_axis [s]':>13} {'baseline [s]':>13} {'ratio':>6}  (median of 5)")
    for n in (10_000, 100_000, 1_000_000):
        w, i = data(n)
        tool, base = medians(
            [
                functools.partial(fit_axis, FS, w, 0.5, current_a=i, settings=s),
                functools.partial(baseline, w, i, s),
            ]
        )
        print(f"{n:>10} {tool:>13.4f} {base:>13.4f} {tool / base:>6.2f}")
    print("target: 1M samples within 1.2x of the baseline")


if __name__ == "__main__":
    main()
