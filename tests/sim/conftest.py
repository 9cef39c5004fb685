"""Shared fixtures of the simulated drive's tests."""

from __future__ import annotations

import logging
from collections.abc import Iterator

import pytest


@pytest.fixture(autouse=True)
def _quiet_p402() -> Iterator[None]:
    """BaseNode402 warns on every statusword read without a TPDO; these tests use SDO."""
    logger = logging.getLogger("canopen.profiles.p402")
    level = logger.level
    logger.setLevel(logging.ERROR)
    yield
    logger.setLevel(level)
