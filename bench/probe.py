"""The probe move and the programs fitted to it, measured: for each case a `tune --sim` run,
the probe's figures and fit, the predicted peak current of the test program and the validation
move (with the margin), the scaling applied and the measured peak current of every recording.

    python bench/probe.py            # the shipped profiles, as they are and at 8 A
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
CASES = (
    ("paper-axis", None),
    ("paper-axis", 8.0),
    ("paper-axis", 0.5),
    ("heavy-axis", None),
    ("cia402-csp", None),
    ("cia402-csp", 8.0),
)


def _profile(tmp: Path, name: str, current_a: float | None) -> Path:
    text = (ROOT / "profiles" / f"{name}.toml").read_text()
    if current_a is not None:
        text = re.sub(r"(?m)^current_a = .*$", f"current_a = {current_a}", text)
    path = tmp / f"{name}-{current_a}.toml"
    path.write_text(text)
    return path


def _peak_a(path: Path) -> float:
    tr = read_trace(path)
    cols = [c for c in (tr.get("current_a"), tr.get("current_cmd_a")) if c is not None]
    return max(float(np.max(np.abs(c))) for c in cols)


def main_() -> None:
    """Run every case and print its figures."""
    for name, current in CASES:
        with tempfile.TemporaryDirectory() as d:
            tmp = Path(d)
            t0 = time.perf_counter()
            r = CliRunner().invoke(
                main, ["tune", "--sim", "--profile", str(_profile(tmp, name, current)), "--out", d]
            )
            wall = time.perf_counter() - t0
            text = " ".join(r.stderr.split())
            print(
                f"== {name}, current_a {current or 'as shipped'}: exit {r.exit_code}, {wall:.1f} s"
            )
            for pat in (
                r"probe move: [^•]*? s(?= •)",
                r"probe: J [^•]*",
                r"(?:test program|validation move) predicted [^•]*",
                r"(?:test program|validation move) scaled [^•]*",
                r"error: .*",
            ):
                for m in re.findall(pat, text):
                    print("  " + m.strip())
            for p in sorted(tmp.rglob("*.csv")):
                print(f"  measured peak current {p.stem}: {_peak_a(p):.3g} A")


if __name__ == "__main__":
    sys.exit(main_())
