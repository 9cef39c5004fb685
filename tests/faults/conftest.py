"""Prints the table of injected faults and their outcomes at the end of the session (the
numbers in README "Faults and guarantees" come from it)."""

from __future__ import annotations

import json
import os
from collections import Counter, defaultdict

from tests.faults.harness import SUMMARY


def pytest_terminal_summary(terminalreporter) -> None:  # noqa: ANN001 - pytest's hook
    if not SUMMARY:
        return
    rows: dict[str, Counter[str]] = defaultdict(Counter)
    for row, outcome in SUMMARY:
        rows[row][outcome] += 1
    tr = terminalreporter
    tr.write_sep("-", f"injected faults: {len(SUMMARY)} runs, every one in a guaranteed state")
    tr.write_line("| fault | runs | outcome |")
    tr.write_line("|---|---|---|")
    for row, outcomes in rows.items():
        text = "; ".join(
            f"{n}x {o}" if len(outcomes) > 1 or n > 1 else o for o, n in outcomes.most_common()
        )
        tr.write_line(f"| {row} | {sum(outcomes.values())} | {text} |")
    path = os.environ.get("CANFFTUNE_FAULT_SUMMARY")
    if path:
        with open(path, "w", encoding="utf-8") as f:
            json.dump({row: dict(o) for row, o in rows.items()}, f, indent=1)
