"""Saving a drive's parameters to non-volatile memory (CiA 301 0x1010, "save").

0x1010 saves one group per subindex: 1 all, 2 communication (0x1000-0x1FFF: heartbeat, SYNC and
PDO parameters), 3 application (the device-profile and drive parameters; on most drives also the
manufacturer's loop gains), 4..127 manufacturer-specific. The tool saves only the group asked
for (``[canopen] store``, ``--store-group``; default application), never "all" unless asked, and
after the run's own settings (heartbeat, 0x6007) have been written back, so they are not saved.

Writing flash takes the drive a while before it answers, so the request waits
``store_timeout_s`` (seconds, not the SDO default). It is never repeated blindly: after a lost
answer the tool asks the drive (a read of the same 0x1010 subindex, with the same long timeout).
A drive that answers has finished writing; saving the same values again stores the same flash
contents, so the request is sent once more. A drive that does not answer stops the run with a
line that says the save is not confirmed.
"""

from __future__ import annotations

import copy
import struct
from dataclasses import dataclass

from ..bus.clock import Clock
from ..config.canopen import store_group_name
from ..errors import BusError, DriveError, SdoAbort
from .node import DriveNode

#: CiA 301 0x1010 "save" signature
SAVE_SIGNATURE = 0x65766173
STORE_INDEX = 0x1010


@dataclass(frozen=True)
class StoreRequest:
    """One save, built without I/O: the 0x1010 subindex, how long the answer may take [s],
    and the object (index; 0x1010 on every CiA 301 drive)."""

    subindex: int
    timeout_s: float
    index: int = STORE_INDEX

    @property
    def what(self) -> str:
        """How messages name it."""
        return (
            f"saving the {store_group_name(self.subindex)} parameters "
            f"(0x{self.index:04X}:{self.subindex})"
        )


@dataclass(frozen=True)
class Stored:
    """A confirmed save: the request, how long the drive took to answer [s] and whether the
    request had to be sent again after a lost answer."""

    request: StoreRequest
    answer_s: float
    resent: bool


def check_store(node: DriveNode, req: StoreRequest) -> None:
    """Before anything moves: the drive saves that group on command (bit 0 of the subindex
    reads 1, CiA 301), else DriveError naming the group."""
    what = f"reading 0x{req.index:04X}:{req.subindex} (can node {node.node_id} save?)"
    try:
        value = node.read_u32(req.index, req.subindex, what)
    except SdoAbort as err:
        raise DriveError(
            f"node {node.node_id} cannot save the {store_group_name(req.subindex)} parameters "
            f"({err}); choose another --store-group or leave out --store"
        ) from err
    if not value & 0x01:
        raise DriveError(
            f"node {node.node_id} does not save the {store_group_name(req.subindex)} parameters "
            f"on command (0x{req.index:04X}:{req.subindex} reads 0x{value:X}); choose another "
            "--store-group or leave out --store"
        )


def store(node: DriveNode, req: StoreRequest, clock: Clock) -> Stored:
    """Send "save" to 0x1010:sub and wait for the answer (module docstring)."""
    slow = copy.copy(node.sdo)  # the same channel, with the flash's timeout
    slow.timeout_s = req.timeout_s
    slow.retries = 1
    asked: list[bool] = []

    def answers_again() -> bool | None:
        asked.append(True)
        try:
            slow.upload(req.index, req.subindex, f"asking node {node.node_id} after {req.what}")
        except BusError:
            return None  # no answer: nobody can tell whether it saved
        return False  # it answers: send the save once more

    t0 = clock.now()
    try:
        slow.download(
            req.index,
            req.subindex,
            struct.pack("<I", SAVE_SIGNATURE),
            req.what,
            idempotent=False,
            took_effect=answers_again,
        )
    except BusError as err:
        if isinstance(err, SdoAbort):
            raise
        raise DriveError(
            f"{req.what}: no answer within {req.timeout_s:g} s"
            + (", nor to the question after it" if asked else "")
            + "; the save is not confirmed (power-cycle the drive and check its gains)"
        ) from err
    return Stored(req, clock.now() - t0, bool(asked))
