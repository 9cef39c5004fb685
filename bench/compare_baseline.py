"""Compare ``canfftune tune --sim --json`` on the shipped profiles against stored results.

    python bench/compare_baseline.py BASELINE_DIR [--rtol 1e-9]

``BASELINE_DIR`` holds ``<profile>.json`` files taken earlier with the same command. For each
shipped profile that has one, the tune is run again in a fresh temporary folder and every number
under ``parameters``, ``gains`` and ``tracking`` is compared; prints the largest relative
difference per profile and exits 1 if one exceeds ``--rtol``.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
KEYS = ("parameters", "gains", "tracking")


def numbers(doc: Any, prefix: str = "") -> Iterator[tuple[str, float]]:
    """Every number in a JSON document, by its dotted path."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from numbers(v, f"{prefix}.{k}" if prefix else k)
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from numbers(v, f"{prefix}[{i}]")
    elif isinstance(doc, int | float) and not isinstance(doc, bool):
        yield prefix, float(doc)


def rel_diff(a: float, b: float) -> float:
    """|a - b| / max(|a|, |b|) (0 for two equal values, also two infinities)."""
    if a == b:
        return 0.0
    if not (math.isfinite(a) and math.isfinite(b)):
        return math.inf
    return abs(a - b) / max(abs(a), abs(b))


def tune(profile: Path, out: Path) -> dict[str, Any]:
    """One ``canfftune tune --sim --json`` run; its JSON document."""
    cmd = ["canfftune", "tune", "--sim", "--profile", str(profile), "--json", "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, check=False)
    if r.returncode != 0:
        raise SystemExit(f"{profile}: exit {r.returncode}: {r.stderr.strip().splitlines()[-1:]}")
    doc: dict[str, Any] = json.loads(r.stdout)
    return doc


def compare(base: dict[str, Any], now: dict[str, Any]) -> tuple[float, str]:
    """Largest relative difference of the compared keys, and where."""
    worst, where = 0.0, ""
    for key in KEYS:
        a = dict(numbers(base.get(key), key))
        b = dict(numbers(now.get(key), key))
        if set(a) != set(b):
            return math.inf, f"{key}: keys differ ({sorted(set(a) ^ set(b))})"
        for path, va in a.items():
            d = rel_diff(va, b[path])
            if d > worst:
                worst, where = d, path
    return worst, where


def main() -> int:
    """Run every profile with a baseline; 0 if all agree within ``--rtol``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("baseline", type=Path)
    ap.add_argument("--rtol", type=float, default=1e-9)
    args = ap.parse_args()
    failed = False
    for base_file in sorted(args.baseline.glob("*.json")):
        profile = ROOT / "profiles" / f"{base_file.stem}.toml"
        if not profile.is_file():
            continue
        with tempfile.TemporaryDirectory() as tmp:
            now = tune(profile, Path(tmp))
        worst, where = compare(json.loads(base_file.read_text()), now)
        ok = worst <= args.rtol
        failed |= not ok
        print(
            f"{base_file.stem:28s} max rel diff {worst:.3g} {where if worst else ''}"
            f"{'' if ok else '  FAIL'}"
        )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
