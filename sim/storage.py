"""0x1010 store parameters of the simulated drive: what each group saves, and the flash write.

Writing "save" (0x65766173) to a subindex of 0x1010 copies one group of parameters into the
"non-volatile" store that :meth:`~canfftune_sim.node.SimDrive.power_cycle` (and NMT reset node)
loads again; NMT reset communication loads the communication group again:

- sub 1, all: what 2 and 3 save;
- sub 2, communication (0x1000-0x1FFF): 0x1016:1 heartbeat consumer, 0x1017 heartbeat producer;
  the CSP drive adds 0x1005/0x1006/0x1007/0x1019 and the PDO parameters 0x1400-0x1BFF;
- sub 3, application (0x2000-0x9FFF): the loop and feedforward gains 0x2000-0x2002, 0x6065, and
  0x6007, 0x6066, 0x6073, 0x607D, 0x607F;
- sub 4, manufacturer (the control loop): the gains 0x2000-0x2002 only.

Any other value aborts 0x08000020. Writing the flash takes ``DriveOptions.store_time_s`` of
world time (0.8 s by default): the drive answers the store request only then, and SDO requests
that arrive meanwhile wait until it is done (they are answered late, in order). :attr:`Storage.log`
records every store (world time, subindex) for tests.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from canopen.sdo import SdoAbortedError

if TYPE_CHECKING:
    from .node import SimDrive

#: 0x1010 subindex -> the group it saves
STORE_GROUPS = {1: "all", 2: "communication", 3: "application", 4: "manufacturer"}
#: the "save" signature (CiA 301)
SAVE_SIGNATURE = 0x65766173
_ABORT_STORE = 0x08000020
#: manufacturer objects of the control loop (group 4)
_LOOP_INDICES = (0x2000, 0x2001, 0x2002)


class Storage:
    """The store of one drive (module docstring)."""

    def __init__(self, drive: SimDrive) -> None:
        self.drive = drive
        #: every store: (world time [s], 0x1010 subindex)
        self.log: list[tuple[float, int]] = []
        #: the communication group as stored ((index, subindex) -> value)
        self.communication: dict[tuple[int, int], Any] = {}

    def save(self, subindex: int, value: int) -> None:
        """A write of ``value`` to 0x1010:``subindex`` (module docstring)."""
        d = self.drive
        if subindex not in STORE_GROUPS or value != SAVE_SIGNATURE:
            raise SdoAbortedError(_ABORT_STORE)
        from .drive_objects import GAIN_ATTRS

        if subindex in (1, 3):
            d._nv_store = d.objects.gains()
            d._nv_objects = d.std.snapshot()
        elif subindex == 4:
            gains = d.objects.gains()
            loop = {a for (i, _), a in GAIN_ATTRS.items() if i in _LOOP_INDICES}
            d._nv_store = {**d._nv_store, **{a: v for a, v in gains.items() if a in loop}}
        if subindex in (1, 2):
            self.communication = {e: d.read_entry(*e) for e in d.communication_entries()}
        self.log.append((d.now(), subindex))
        busy_s = d.options.store_time_s
        if busy_s > 0 and d.world is not None:
            d.sdo.hold()  # the answer to this request leaves when the flash is written
            d.timers.set("store", d.now() + busy_s, d.sdo.release)

    def load_communication(self) -> None:
        """Load the stored communication group (at power-on and NMT reset communication)."""
        d = self.drive
        for (index, sub), value in self.communication.items():
            d.write_entry(index, sub, value)
