"""How many inputs the fuzz tests tried and how they ended (printed by conftest.py)."""

from __future__ import annotations

from collections import Counter

#: kind of input -> inputs tried in this session
FUZZ: Counter[str] = Counter()
#: kind of input -> inputs that gave a valid result (the others: a clean error)
VALID: Counter[str] = Counter()


def record(kind: str, valid: bool) -> None:
    FUZZ[kind] += 1
    if valid:
        VALID[kind] += 1
