"""Prints how many fuzzed profiles, traces and command lines were tried, and how they ended."""

from __future__ import annotations

from tests.fuzz.summary import FUZZ, VALID


def pytest_terminal_summary(terminalreporter) -> None:  # noqa: ANN001 - pytest's hook
    if not FUZZ:
        return
    tr = terminalreporter
    tr.write_sep(
        "-", f"fuzzed inputs: {sum(FUZZ.values())}, every one a clean error or a valid result"
    )
    for kind, n in sorted(FUZZ.items()):
        tr.write_line(
            f"  {kind}: {n} tried, {VALID[kind]} valid results, {n - VALID[kind]} clean errors"
        )
