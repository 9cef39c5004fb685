"""Start time of the command line: how long ``canfftune --help``, a subcommand's help and a usage
error take, as a user waits for them (a fresh process, warm file cache).

Each command runs once to warm the cache, then 10 times; the median and the range of the wall
time are printed [s] (target: under 0.3 s for help and usage errors). ``python -c pass`` is
printed as the floor a Python process costs here. Run: ``python bench/cli_start.py``.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time

RUNS = 10
COMMANDS = {
    "python -c pass (floor)": [sys.executable, "-c", "pass"],
    "canfftune --help": [sys.executable, "-m", "canfftune", "--help"],
    "canfftune tune --help": [sys.executable, "-m", "canfftune", "tune", "--help"],
    "canfftune tune (usage error)": [sys.executable, "-m", "canfftune", "tune", "--sim", "--seed"],
    "canfftune identify (usage error)": [sys.executable, "-m", "canfftune", "identify"],
}


def wall_s(argv: list[str]) -> float:
    """Wall time of one run of ``argv`` [s], output discarded."""
    t0 = time.perf_counter()
    subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
    return time.perf_counter() - t0


def main() -> None:
    print(f"{'command':36} {'median [s]':>10} {'min [s]':>8} {'max [s]':>8}  (of {RUNS} warm runs)")
    for name, argv in COMMANDS.items():
        wall_s(argv)  # warm the file cache
        times = [wall_s(argv) for _ in range(RUNS)]
        print(f"{name:36} {statistics.median(times):10.3f} {min(times):8.3f} {max(times):8.3f}")


if __name__ == "__main__":
    main()
