"""``scan``: which nodes answer on a bus, what they say about themselves (0x1000, 0x1008,
0x1018) and which profiles fit them.

canopen's NodeScanner only collects node ids; the scan also counts the answers to its one
request per id, so two devices with the same node id (whose identity reads may then be
mangled) are warned about.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import canopen

from ..bus.clock import MONOTONIC, Clock
from ..config.profile import Profile, load_profile
from ..config.tables import read_toml
from ..drive.node import DriveNode
from ..errors import DriveTimeout, ProfileError, SdoAbort


@dataclass(frozen=True)
class NodeInfo:
    """A node that answered, and what it says about itself (None: not readable).

    ``answers`` counts the frames that answered the scan's one request to this node id: more
    than one means two devices share the id, and what was read from it may be mangled."""

    node_id: int
    device_type: int | None
    vendor_id: int | None
    product_code: int | None
    revision: int | None
    serial: int | None
    device_name: str | None
    answers: int = 1

    @property
    def identity(self) -> tuple[int | None, int | None, int | None]:
        """Vendor id, product code, revision (None where unreadable)."""
        return self.vendor_id, self.product_code, self.revision

    @property
    def warning(self) -> str | None:
        """Why this row cannot be trusted, if it cannot."""
        if self.answers <= 1:
            return None
        return (
            f"{self.answers} answers to one request: two devices with node id {self.node_id}? "
            "identity reads may be mangled; give each device its own node id"
        )


#: the first bytes of a node's answer to the scan's request (upload of 0x1000:0, or its abort)
_SCAN_OBJECT = b"\x00\x10\x00"


class _AnswerCounter:
    """Counts the SDO answers (0x580 + id) to the scan's request, per node id."""

    def __init__(self, net: canopen.Network, limit: int) -> None:
        self.net, self.ids = net, range(1, limit + 1)
        self.counts: dict[int, int] = {}

    def _on(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if bytes(data[1:4]) == _SCAN_OBJECT:
            node_id = can_id - 0x580
            self.counts[node_id] = self.counts.get(node_id, 0) + 1

    def __enter__(self) -> _AnswerCounter:
        for i in self.ids:
            self.net.subscribe(0x580 + i, self._on)
        return self

    def __exit__(self, *exc: object) -> None:
        for i in self.ids:
            self.net.unsubscribe(0x580 + i, self._on)


def _u32(node: DriveNode, index: int, sub: int) -> int | None:
    try:
        return node.read_u32(index, sub, f"reading 0x{index:04X}:{sub}")
    except (SdoAbort, DriveTimeout):
        return None


def _name(node: DriveNode) -> str | None:
    try:
        data = node.sdo.upload(0x1008, 0, "reading the device name (0x1008)")
    except (SdoAbort, DriveTimeout):
        return None
    return data.decode("latin-1").rstrip("\0")


def _info(
    net: canopen.Network, node_id: int, sdo_timeout_s: float, answers: int, clock: Clock
) -> NodeInfo:
    node = DriveNode(net, node_id, sdo_timeout_s, retries=0, clock=clock)
    try:
        name = _name(node)
        vendor, product, revision, serial = (_u32(node, 0x1018, s) for s in range(1, 5))
        return NodeInfo(
            node_id, _u32(node, 0x1000, 0), vendor, product, revision, serial, name, answers
        )
    finally:
        node.detach()


def scan_bus(
    net: canopen.Network,
    wait_s: float = 0.5,
    sdo_timeout_s: float = 0.3,
    limit: int = 127,
    clock: Clock = MONOTONIC,
) -> list[NodeInfo]:
    """Ask every node id 1..``limit`` (canopen's NodeScanner: an SDO read of 0x1000), wait
    ``wait_s`` [s] of ``clock`` for answers (counted per node id, see
    :attr:`NodeInfo.answers`), then read each responder's identity by SDO (``sdo_timeout_s``
    [s] per request, no retry)."""
    already = set(net.scanner.nodes)
    net.scanner.reset()
    with _AnswerCounter(net, limit) as counter:
        net.scanner.search(limit)
        clock.sleep_until(clock.now() + wait_s)  # the answers arrive on the notifier thread
        drain = getattr(clock, "drain", None)
        if drain is not None:
            drain()
    found = sorted(set(net.scanner.nodes) | already)
    return [
        _info(net, node_id, sdo_timeout_s, counter.counts.get(node_id, 1), clock)
        for node_id in found
        if node_id not in net.nodes  # a node this network already talks to
    ]


def fitting_profiles(info: NodeInfo, profiles: Iterable[Profile]) -> list[Profile]:
    """The profiles whose [drive.identity] the node matches (every field the profile sets; a
    profile that sets none fits nothing)."""
    fits = []
    for p in profiles:
        i = p.drive.identity
        want = (i.vendor_id, i.product_code, i.revision)
        if any(w is not None for w in want) and all(
            w is None or g == w for g, w in zip(info.identity, want, strict=True)
        ):
            fits.append(p)
    return fits


def load_profiles(paths: Iterable[Path]) -> tuple[list[Profile], list[str]]:
    """Profiles from files and folders (``*.toml``; machine files are skipped); the second
    list says which files could not be read as profiles, and why."""
    files: list[Path] = []
    for p in paths:
        files.extend(sorted(p.glob("*.toml")) if p.is_dir() else [p])
    profiles, problems = [], []
    for f in files:
        try:
            profiles.append(load_profile(f))
        except ProfileError as err:
            try:
                doc = read_toml(f)
            except ProfileError:
                doc = {}
            if "axis" not in doc and "machine" not in doc:  # a machine file is no profile
                problems.append(str(err))
    return profiles, problems
