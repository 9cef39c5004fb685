"""Filter + fit time of the identification for 10k, 100k and 1M samples (prints a table).

Target: 1M samples under 0.3 s on the 2-core CI machine. Data: the paper program repeated to
length, model-equation current plus 2 % noise (seeded).
"""

from __future__ import annotations

import math
import time

import numpy as np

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


def main() -> None:
    print(f"{'samples':>10} {'best of 5 [s]':>14} {'samples/s':>12}")
    for n in (10_000, 100_000, 1_000_000):
        w, i = data(n)
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            fit_axis(FS, w, 0.5, current_a=i, settings=FitSettings())
            times.append(time.perf_counter() - t0)
        best = min(times)
        print(f"{n:>10} {best:>14.4f} {n / best:>12.3g}")


if __name__ == "__main__":
    main()
