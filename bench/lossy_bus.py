"""A whole `tune --sim` of a table profile on a bus that loses frames at random: does every
transfer complete, and what does the loss cost on the wire?

    python bench/lossy_bus.py [profile] [--seeds 5] [--bitrate 500000]

For each loss rate (0 %, 0.1 %, 1 %, 5 % of the frames in each direction, lost between the
simulated drive and the bus: ``sim/faults.py`` FaultPlan(drop=...), seeded) and seed, one
in-process run (virtual time) with the tool's defaults (SDO timeout 0.5 s, 2 retries of an
expedited exchange, 10 starts of a block transfer, then segmented): whether it completed
(else the step and the line), frames and wire time on the simulated wire, the virtual time the
run took, and whether the table went in pieces (after a failed whole download) or the node's
transfers went segmented.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RATES = (0.0, 0.001, 0.01, 0.05)


def one(profile: Path, rate: float, seed: int, bitrate: int) -> dict[str, Any]:
    """One run: completed, frames, wire time [s], virtual and wall time [s]."""
    from canfftune.bus.network import network
    from canfftune.bus.simulated import simulated_bus
    from canfftune.config.profile import load_profile
    from canfftune.drive.drive import Drive
    from canfftune.errors import TuneFailed
    from canfftune.motion.path import QuietReporter
    from canfftune.workflow.run import Run, TuneOptions
    from canfftune_sim.faults import FaultPlan

    prof = load_profile(profile)
    faults = FaultPlan(seed=seed, drop=rate) if rate else None
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        with simulated_bus([(profile, None)], seed=None, bitrate=bitrate, faults=faults) as sim:
            start = sim.bus_stats()
            line, pieces = "ok", 0
            with network(sim.config, sim.clock) as net:
                drive = Drive(net, prof, clock=sim.clock)
                run = Run(drive, TuneOptions(out_dir=Path(tmp), clock=sim.clock), QuietReporter())
                try:
                    run.execute()
                except TuneFailed as err:
                    line = str(err)
                segmented = drive.sdo.block_failing
                pieces = sum(1 for r in sim.session.drive.requests if r[:3] == ("write", 0x2012, 0))
            stats = sim.bus_stats()
        wall = time.perf_counter() - t0
    return {
        "ok": line == "ok",
        "line": line,
        "frames": stats["frames"] - start["frames"],
        "wire_s": stats["wire_time_s"] - start["wire_time_s"],
        "elapsed_s": stats["elapsed_s"] - start["elapsed_s"],
        "wall_s": wall,
        "pieces": pieces,
        "segmented": segmented,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("profile", nargs="?", default=str(ROOT / "profiles" / "paper-axis.toml"))
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--bitrate", type=int, default=500_000)
    args = ap.parse_args()
    profile = Path(args.profile)
    print(f"{profile.name} at {args.bitrate // 1000} kbit/s, seeds 1..{args.seeds}")
    print(
        f"{'loss':>6} {'completed':>9} {'frames':>15} {'wire [s]':>15} {'run [s]':>13} "
        f"{'wall [s]':>9}  pieces/segmented"
    )
    for rate in RATES:
        runs = [one(profile, rate, seed, args.bitrate) for seed in range(1, args.seeds + 1)]
        ok = sum(r["ok"] for r in runs)

        def span(key: str, fmt: str, rs: list[dict[str, Any]] = runs) -> str:
            vals = [r[key] for r in rs]
            return f"{format(statistics.median(vals), fmt)} ({format(max(vals), fmt)})"

        extra = ", ".join(f"{r['pieces']}{'/seg' if r['segmented'] else ''}" for r in runs)
        print(
            f"{rate:>6.1%} {ok:>4}/{len(runs):<4} {span('frames', '.0f'):>15} "
            f"{span('wire_s', '.2f'):>15} {span('elapsed_s', '.1f'):>13} "
            f"{statistics.median(r['wall_s'] for r in runs):>9.2f}  {extra}"
        )
        for r in runs:
            if not r["ok"]:
                print(f"        {r['line'][:150]}")
    print("frames, wire and run time: median (max) of the seeds; pieces: table pieces written")


if __name__ == "__main__":
    sys.exit(main())
