"""One CANopen node without a profile: the SDO channel (with the one exchange policy of
:mod:`canfftune.bus.sdo`), typed objects by :class:`~canfftune.config.objects.ObjectRef`, the
identity (0x1018) and the node-reset check.

A boot-up message from the node after the :class:`DriveNode` was created (the node reset,
losing its state, program and unsaved parameters) makes every later SDO fail with a DriveError
until :meth:`DriveNode.accept_reset` (the rollback calls it). So does an alarm of a watch added
with :meth:`DriveNode.add_watch` (a lost heartbeat, an EMCY that stops the run, another master),
until the watch is removed; a loop that sends no SDO (the CSP stream) calls
:meth:`DriveNode.check_alarms` itself.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Protocol

import canopen

from ..bus.clock import MONOTONIC, Clock
from ..bus.sdo import SdoClient
from ..config.objects import ObjectRef
from ..errors import DriveError
from .objects import decode, encode

#: CiA 301 identity object
IDENTITY_INDEX = 0x1018


class Watch(Protocol):
    """Something that can stop a run: :meth:`alarm` is its one line once it must."""

    def alarm(self) -> str | None:
        """The one line that stops the run, None while all is well."""
        ...


class DriveNode:
    """One node on a canopen.Network (module docstring).

    ``sdo_timeout_s`` [s] is how long one SDO request waits for its answer (on ``clock``),
    ``retries`` how often a lost exchange is repeated.
    """

    def __init__(
        self,
        net: canopen.Network,
        node_id: int,
        sdo_timeout_s: float = 0.5,
        retries: int = 2,
        clock: Clock = MONOTONIC,
    ) -> None:
        self.node_id = node_id
        self.network = net
        self.node = canopen.RemoteNode(node_id, canopen.ObjectDictionary())
        net.add_node(self.node)
        self.sdo = SdoClient(
            self.node, sdo_timeout_s, retries, guard=self._check_reset, clock=clock
        )
        self._boot_ups = 0
        self._boot_ups_accepted = 0
        self._watches: list[Watch] = []
        self.node.nmt.add_heartbeat_callback(self._on_nmt_state)

    def detach(self) -> None:
        """Take the node off the network again (the network keeps running)."""
        if self.network.get(self.node_id) is self.node:
            del self.network[self.node_id]

    # --- node reset -------------------------------------------------------------------------
    def _on_nmt_state(self, state: int) -> None:
        if state == 0:  # boot-up: the node (re)started
            self._boot_ups += 1

    @property
    def boot_ups(self) -> int:
        """Boot-up messages from the node since the DriveNode was created."""
        return self._boot_ups

    @property
    def was_reset(self) -> bool:
        """A boot-up message arrived since the node was created (or the last accept_reset)."""
        return self._boot_ups > self._boot_ups_accepted

    def accept_reset(self) -> None:
        """Go on talking to a node that reset (the rollback does, to make it safe)."""
        self._boot_ups_accepted = self._boot_ups

    def unjam(self) -> None:
        """Talk to the node again after an interrupt (the rollback does first): a fresh SDO
        answer queue where the interrupt left the old one's lock held
        (:meth:`~canfftune.bus.sdo.SdoClient.unjam`)."""
        self.sdo.unjam()

    def _check_reset(self) -> None:
        if self.was_reset:
            raise DriveError(
                f"node {self.node_id} reset itself (boot-up message) "
                "during the run: its state, program and unsaved parameters are "
                "gone"
            )
        self.check_alarms()

    # --- watches ----------------------------------------------------------------------------
    def add_watch(self, watch: Watch) -> None:
        """From now on every exchange first asks ``watch`` (module docstring)."""
        if watch not in self._watches:
            self._watches.append(watch)

    def remove_watch(self, watch: Watch) -> None:
        """Stop asking ``watch`` (no-op if it was not added)."""
        if watch in self._watches:
            self._watches.remove(watch)

    def alarm(self) -> str | None:
        """The first watch's alarm, None if none has one."""
        for watch in list(self._watches):
            text = watch.alarm()
            if text is not None:
                return text
        return None

    def check_alarms(self) -> None:
        """DriveError with the first watch's alarm, if one has one (cheap: no bus I/O)."""
        text = self.alarm()
        if text is not None:
            raise DriveError(text)

    # --- objects ----------------------------------------------------------------------------
    def read_ref(self, ref: ObjectRef, name: str) -> float | int:
        """Read one numeric object (``name`` names it in messages)."""
        return decode(ref, self.sdo.upload(ref.index, ref.subindex, f"reading {name} ({ref})"))

    def write_ref(
        self,
        ref: ObjectRef,
        name: str,
        value: float | int,
        idempotent: bool = True,
        took_effect: Callable[[], bool | None] | None = None,
    ) -> None:
        """Write one numeric object; see :meth:`canfftune.bus.sdo.SdoClient.run` for
        ``idempotent`` and ``took_effect``."""
        self.sdo.download(
            ref.index,
            ref.subindex,
            encode(ref, value),
            f"writing {name} = {value!r} ({ref})",
            idempotent=idempotent,
            took_effect=took_effect,
        )

    def identity(self) -> tuple[int, int, int]:
        """0x1018 vendor id, product code, revision. First aborts any SDO transfer an earlier
        session left open (a server stuck in a block transfer reads every request as data)."""
        self.sdo.abort_transfer(0, 0)
        vals = []
        for sub, name in ((1, "vendor id"), (2, "product code"), (3, "revision")):
            what = f"reading identity {name} (0x{IDENTITY_INDEX:04X}:{sub})"
            data = self.sdo.upload(IDENTITY_INDEX, sub, what)
            vals.append(struct.unpack_from("<I", data.ljust(4, b"\0"))[0])
        return vals[0], vals[1], vals[2]

    def read_u32(self, index: int, subindex: int, what: str) -> int:
        """An unsigned 32-bit object (shorter answers are zero-extended)."""
        data = self.sdo.upload(index, subindex, what)
        value: int = struct.unpack_from("<I", data.ljust(4, b"\0"))[0]
        return value

    def emcy_codes(self) -> list[int]:
        """The error codes of the EMCY messages the node sent, oldest first, once each."""
        return list(dict.fromkeys(e.code for e in self.node.emcy.active))
