"""``[canopen]``: defaults, ranges, the store group, the heartbeat loss time from the bit rate."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from canfftune.config.canopen import heartbeat_timeout_ms_for, store_subindex
from canfftune.config.profile import profile_from_dict
from canfftune.errors import ProfileError

BASE = tomllib.loads(Path("profiles/paper-axis.toml").read_text())


def _load(**canopen):
    return profile_from_dict({**BASE, "canopen": canopen}, "p.toml").canopen


def test_defaults():
    c = profile_from_dict(BASE, "p.toml").canopen
    assert (c.tool_node_id, c.heartbeat_ms, c.heartbeat_timeout_ms) == (127, 50, 0)
    assert (c.store_subindex, c.store_timeout_s, c.emcy_warning_mask) == (3, 5.0, 0x08)
    assert c.resolved(1_000_000).heartbeat_timeout_ms == 150
    assert c.resolved(None).heartbeat_timeout_ms == 345  # 125 kbit/s assumed


@pytest.mark.parametrize(
    "bitrate,ms", [(1_000_000, 150), (500_000, 150), (250_000, 208), (125_000, 345)]
)
def test_the_loss_time_covers_a_sub_block(bitrate, ms):
    assert heartbeat_timeout_ms_for(50, bitrate) == ms
    assert heartbeat_timeout_ms_for(50, bitrate, thread_timed=True) == 1000  # a host's stalls


def test_values():
    c = _load(store="all", tool_node_id=100, heartbeat_ms=20, heartbeat_timeout_ms=60)
    assert (c.store_subindex, c.tool_node_id, c.resolved(125_000).heartbeat_timeout_ms) == (
        1,
        100,
        60,
    )
    assert _load(store=7).store_subindex == 7
    assert [store_subindex(v) for v in ("communication", "4", 3, "x", True)] == [
        2,
        4,
        None,
        None,
        None,
    ]


@pytest.mark.parametrize(
    "table,words",
    [
        ({"store": "everything"}, "canopen.store = 'everything': expected application"),
        ({"tool_node_id": 0}, "canopen.tool_node_id = 0: expected an integer 1..127"),
        ({"heartbeat_ms": 50, "heartbeat_timeout_ms": 80}, "expected an integer 100..65535"),
        ({"emcy_warning_mask": 0x09}, "bit 0 (generic error) is set"),
        ({"heartbeat": 5}, "unknown key"),
    ],
)
def test_bad_values_name_the_key(table, words):
    with pytest.raises(ProfileError, match=None) as err:
        _load(**table)
    assert words in str(err.value)
