"""N tune runs in a row on the CSP path against the free-running standard drive with the
measured host timing (SYNC from the bus' periodic sender, late setpoints, stalls), one seed
each: kept or the stop, the tracking ratio, J (identified, and the J whose gains stayed after
the refinement, with its iterations), and the late setpoints of every move.

    python bench/csp_runs.py            # seeds 0-9 at 500 Hz
    python bench/csp_runs.py 20 250     # seeds 0-19 at 250 Hz
    python bench/csp_runs.py 5 1250 ideal   # a host that is never late (the drive as it is)
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from canfftune.errors import TuneFailed  # noqa: E402
from canfftune.workflow.run import Run, TuneOptions  # noqa: E402
from tests.csp.harness import STANDARD_PROFILE, Quiet, bench, profile  # noqa: E402


def _late(ui: Quiet) -> list[str]:
    """The late setpoints of every move of a run, from its step lines."""
    return [s.split("late setpoints ")[1].split(",")[0] for s in ui.steps if "late setpoints" in s]


def main() -> None:
    """Run the seeds and print one line each, then the summary."""
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    hz = float(sys.argv[2]) if len(sys.argv) > 2 else 500.0
    timing = sys.argv[3] if len(sys.argv) > 3 else "measured"
    kept, ratios, j_err, j_used = 0, [], [], []
    for seed in range(n):
        t0 = time.perf_counter()
        with bench(profile(STANDARD_PROFILE, cycle_hz=hz), timing=timing, seed=seed) as b:
            with tempfile.TemporaryDirectory() as out:
                ui = Quiet()
                run = Run(b.drive, TuneOptions(out_dir=Path(out), clock=b.clock), ui)
                try:
                    res = run.execute()
                except TuneFailed as err:
                    print(f"seed {seed}: stopped: {err} (late setpoints per move {_late(ui)})")
                    continue
        assert res.tracking is not None and res.outcome is not None
        kept += 1
        ratios.append(res.tracking.ratio)
        j_err.append(res.outcome.ident.j_kgm2.value / 0.001 - 1.0)
        proof = res.proof
        j_used.append(proof.used.params[0] / 0.001 - 1.0 if proof else j_err[-1])
        iters = len(proof.trials) - 1 if proof else 0
        print(
            f"seed {seed}: kept, {res.tracking.ratio:.1f}x, J {100 * j_err[-1]:+.2f} % "
            f"identified, {100 * j_used[-1]:+.2f} % used ({iters} iteration(s)) "
            f"(late setpoints per move {_late(ui)}, {time.perf_counter() - t0:.1f} s)"
        )
    if ratios:
        print(
            f"{kept}/{n} kept at {hz:g} Hz; ratio {min(ratios):.1f}-{max(ratios):.1f}x; "
            f"J {100 * min(j_err):+.2f}..{100 * max(j_err):+.2f} % identified, "
            f"{100 * min(j_used):+.2f}..{100 * max(j_used):+.2f} % used"
        )


if __name__ == "__main__":
    main()
