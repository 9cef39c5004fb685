"""What the guest session refuses from what it heard, and the backup's run settings."""

from __future__ import annotations

import copy

import pytest

from canfftune.bus.watch import Survey, SyncSeen
from canfftune.config.canopen import CanopenSettings
from canfftune.errors import BackupError
from canfftune.workflow.backup import backup_from_dict
from canfftune.workflow.guest import GuestPolicy, refusal

QUIET = Survey(0.5)
SYNC = Survey(0.5, syncs=(SyncSeen(0x80, 250, 500.0),))
NMT = Survey(0.5, nmt=((0x01, 0),))
TABLE = GuestPolicy(CanopenSettings())
CSP = GuestPolicy(CanopenSettings(), sends_sync_and_nmt=True)
EXTERNAL = GuestPolicy(CanopenSettings(), "external", sends_sync_and_nmt=True)


@pytest.mark.parametrize(
    "survey,policy,start",
    [
        (QUIET, CSP, None),
        (SYNC, TABLE, None),
        (NMT, TABLE, None),
        (SYNC, CSP, "another SYNC producer is active (COB-ID 0x080 at 500 Hz)"),
        (SYNC, EXTERNAL, None),
        (QUIET, EXTERNAL, "--sync external: no SYNC on the bus in 0.50 s"),
        (NMT, CSP, "another NMT master is active (NMT command start to all nodes"),
        (Survey(0.5, foreign_sdo=(1,)), TABLE, "another SDO client talks to node 1"),
        (Survey(0.5, tool_id_frames=(0x77F,)), TABLE, "node id 127, the tool's, is in use"),
        (Survey(0.5, guarded=(3,)), CSP, "another NMT master is active (node guarding of node 3"),
    ],
)
def test_refusal(survey, policy, start):
    why = refusal(survey, policy)
    assert (why is None) if start is None else why.startswith(start), why


def _doc():
    return {
        "canfftune_backup": 2,
        "node_id": 1,
        "identity": {"vendor_id": 1, "product_code": 2, "revision": 3},
        "objects": [
            {"name": "kaff", "index": 0x2001, "subindex": 1, "type": "real32", "value": 4.0}
        ],
        "run_settings": [
            {
                "name": "heartbeat_consumer",
                "index": 0x1016,
                "subindex": 1,
                "type": "uint32",
                "value": 0,
            },
            {
                "name": "abort_connection",
                "index": 0x6007,
                "subindex": 0,
                "type": "int16",
                "value": 1,
            },
        ],
    }


def test_the_run_settings_of_a_backup():
    b = backup_from_dict(_doc())
    assert [(o.name, str(o.ref), o.value) for o in b.run_settings] == [
        ("heartbeat_consumer", "0x1016:1", 0),
        ("abort_connection", "0x6007:0", 1),
    ]
    assert b.values() == {"kaff": 4.0}  # the gains stay the gains
    bad = copy.deepcopy(_doc())
    bad["run_settings"][0]["name"] = "kaff"
    with pytest.raises(BackupError, match="not a run setting"):
        backup_from_dict(bad)
