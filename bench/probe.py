"""The limits of motion, measured: for each case a `tune --sim` run, the holding current, the
drive's limits set for the run, the probe's figures and fit, the predicted peak current and
following error of the test program and the validation move (with the margin), the scaling
applied, and the measured peak current and following error of every recording.

    python bench/probe.py            # the shipped profiles, as they are, at 8 A and 0.5 A, and
                                     # the paper axis on a drive whose window is 2000 counts
"""

from __future__ import annotations

import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from canfftune.cli import main
from canfftune.traces.trace import read_trace

ROOT = Path(__file__).resolve().parents[1]
#: (profile, current_a or None, the simulated drive's following-error window [counts] or None)
CASES = (
    ("paper-axis", None, None),
    ("paper-axis", 8.0, None),
    ("paper-axis", 0.5, None),
    ("paper-axis", None, 2000),
    ("heavy-axis", None, None),
    ("cia402-csp", None, None),
    ("cia402-csp", 8.0, None),
    ("cia402-csp", None, 2000),
)


def _profile(tmp: Path, name: str, current_a: float | None, window: int | None) -> Path:
    text = (ROOT / "profiles" / f"{name}.toml").read_text()
    if current_a is not None:
        text = re.sub(r"(?m)^current_a = .*$", f"current_a = {current_a}", text)
    if window is not None:
        text = re.sub(
            r"(?m)^following_error_counts = .*$", f"following_error_counts = {window}", text
        )
    path = tmp / f"{name}-{current_a}-{window}.toml"
    path.write_text(text)
    return path


def _peaks(path: Path) -> str:
    tr = read_trace(path)
    cols = [c for c in (tr.get("current_a"), tr.get("current_cmd_a")) if c is not None]
    out = f"current {max(float(np.max(np.abs(c))) for c in cols):.3g} A" if cols else ""
    demand, actual = tr.get("position_demand_rad"), tr.get("position_rad")
    if demand is not None and actual is not None:
        out += f", following error {float(np.max(np.abs(demand - actual))):.3g} rad"
    return out


def main_() -> None:
    """Run every case and print its figures."""
    for name, current, window in CASES:
        with tempfile.TemporaryDirectory() as d:
            tmp = Path(d)
            t0 = time.perf_counter()
            prof = _profile(tmp, name, current, window)
            r = CliRunner().invoke(main, ["tune", "--sim", "--profile", str(prof), "--out", d])
            wall = time.perf_counter() - t0
            text = " ".join(r.stderr.split())
            drive = f", drive window {window} counts" if window else ""
            print(
                f"== {name}, current_a {current or 'as shipped'}{drive}: exit {r.exit_code}, "
                f"{wall:.1f} s"
            )
            for pat in (
                r"holding current [0-9.]+ A[^•]*",
                r"drive limits for the run: [^•]*",
                r"probe move: [^•]*? s(?= •)",
                r"probe: J [^•]*",
                r"(?:test program|validation move) predicted [^•]*",
                r"(?:test program|validation move) scaled [^•]*",
                r"error: .*",
            ):
                for m in re.findall(pat, text):
                    print("  " + m.strip())
            for p in sorted(tmp.rglob("*.csv")):
                print(f"  measured peak {p.stem}: {_peaks(p)}")


if __name__ == "__main__":
    sys.exit(main_())
