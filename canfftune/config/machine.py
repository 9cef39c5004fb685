"""Machine files: several axes on one bus (docs/machine.md), read with the shared table reader.

A machine file (TOML) lists the axes, each a profile and a node id::

    [machine]
    name = "three-axis demo"
    on_failure = "stop"              # or "continue" with the next axis

    [[axis]]
    name = "x"
    profile = "paper-axis.toml"      # relative to the machine file
    node_id = 1                      # optional: the profile's [drive] node_id
    # independent = "table-axes"     # axes naming the same group may move at the same time

:func:`load_machine` validates it into frozen dataclasses (:class:`Machine`,
:class:`MachineAxis`) and every profile with it (and each CSP axis' ``[csp]``). Only axes in the
same ``independent`` group ever move at the same time; at most one CSP axis per group (a bus has
one SYNC producer), and no two axes may share a node id or a COB-ID.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args

from ..errors import ProfileError
from .csp import csp_config
from .profile import Profile, load_profile
from .tables import Table, read_toml

OnFailure = Literal["stop", "continue"]
HINT = "docs/machine.md"


@dataclass(frozen=True)
class MachineAxis:
    """One axis: its name, profile (with the machine's node id applied) and group."""

    name: str
    profile_path: Path
    node_id: int
    profile: Profile
    #: axes sharing a group are mechanically independent and may move at the same time
    group: str | None = None


@dataclass(frozen=True)
class Machine:
    """A machine file, validated: its path, name, what a failure does, and the axes."""

    path: str
    name: str
    on_failure: OnFailure
    axes: tuple[MachineAxis, ...]

    def batches(self) -> list[tuple[MachineAxis, ...]]:
        """The order of the run: one axis at a time, a group together where its first axis
        stands in the file."""
        out: list[tuple[MachineAxis, ...]] = []
        done: set[str] = set()
        for axis in self.axes:
            if axis.group is None:
                out.append((axis,))
            elif axis.group not in done:
                done.add(axis.group)
                out.append(tuple(a for a in self.axes if a.group == axis.group))
        return out


def reserved_ids(node_id: int) -> set[int]:
    """COB-IDs a node uses besides its PDOs: EMCY, SDO both ways, heartbeat."""
    return {0x80 + node_id, 0x580 + node_id, 0x600 + node_id, 0x700 + node_id}


def _pdo_ids(axis: MachineAxis) -> list[int]:
    if axis.profile.drive.motion != "csp":
        return []
    cfg = csp_config(axis.profile)
    return [s.can_id("rpdo", axis.node_id) for s in cfg.rpdos] + [
        s.can_id("tpdo", axis.node_id) for s in cfg.tpdos
    ]


def machine_from_dict(data: Mapping[str, Any], path: str, base: Path) -> Machine:
    """Validate a parsed machine file; profile paths are relative to ``base``."""
    top = Table(path, "", dict(data), HINT)
    head = top.table("machine") if top.has("machine") else Table(path, "machine", {}, HINT)
    top.raw("machine", None)
    raw = top.raw("axis", None)
    if not isinstance(raw, list) or not raw:
        top.done()
        raise top.fail("axis", f"= {raw!r}: expected one or more [[axis]] tables")
    top.done()
    name = head.string("name", default=Path(path).stem)
    on_failure = head.choice("on_failure", get_args(OnFailure), default="stop")
    head.done()
    axes = [_axis(t, base) for t in top.tables("axis")]
    _check_axes(path, axes)
    return Machine(path, name, on_failure, tuple(axes))


def _axis(t: Table, base: Path) -> MachineAxis:
    name = t.raw("name", None)
    if (
        not isinstance(name, str)
        or not name
        or not name.replace("-", "").replace("_", "").isalnum()
    ):
        raise t.fail(
            "name",
            f"= {name!r}: expected a name of letters, digits, - "
            "and _ (it names the axis' output folder)",
        )
    prof_raw = t.raw("profile", None)
    if not isinstance(prof_raw, str) or not prof_raw:
        raise t.fail("profile", f"= {prof_raw!r}: expected the path of a profile")
    prof_path = Path(prof_raw) if Path(prof_raw).is_absolute() else base / prof_raw
    if not prof_path.is_file():
        raise t.fail("profile", f"= {prof_raw!r}: no such file ({prof_path})")
    group = t.string("independent") if t.has("independent") else None
    t.raw("independent", None)
    profile = load_profile(prof_path)
    node_id = t.integer("node_id", 1, 127, default=profile.drive.node_id)
    t.done()
    profile = dataclasses.replace(
        profile, drive=dataclasses.replace(profile.drive, node_id=node_id)
    )
    if profile.drive.motion == "csp":
        csp_config(profile)  # refuse a bad [csp] before anything moves
    return MachineAxis(name, prof_path, node_id, profile, group)


def _fail(path: str, key: str, msg: str) -> ProfileError:
    return ProfileError(path, key, msg)


def _check_axes(path: str, axes: Sequence[MachineAxis]) -> None:
    """Names and node ids unique, one CSP axis per group, no COB-ID used twice."""
    names: dict[str, int] = {}
    nodes: dict[int, str] = {}
    for i, a in enumerate(axes):
        if a.name in names:
            raise _fail(
                path, f"axis[{i}].name", f"= {a.name!r}: axis[{names[a.name]}] has the same name"
            )
        names[a.name] = i
        if a.node_id in nodes:
            raise _fail(
                path,
                f"axis[{i}].node_id",
                f"= {a.node_id}: axis {nodes[a.node_id]!r} "
                "is on the same node; one bus, one node per id",
            )
        nodes[a.node_id] = a.name
    for group in sorted({a.group for a in axes if a.group is not None}):
        csp = [a.name for a in axes if a.group == group and a.profile.drive.motion == "csp"]
        if len(csp) > 1:
            i = next(i for i, a in enumerate(axes) if a.name == csp[1])
            raise _fail(
                path,
                f"axis[{i}].independent",
                f"= {group!r}: axes {', '.join(csp)} "
                "both stream CSP; a bus has one SYNC producer, so they cannot move at "
                "the same time",
            )
    _check_cob_ids(path, axes)


def _check_cob_ids(path: str, axes: Sequence[MachineAxis]) -> None:
    used: dict[int, str] = {}
    for a in axes:
        for cob in reserved_ids(a.node_id):
            used[cob] = f"axis {a.name!r} (node {a.node_id})"
    for i, a in enumerate(axes):
        for cob in _pdo_ids(a):
            if cob in used:
                raise _fail(
                    path,
                    f"axis[{i}]",
                    f"PDO COB-ID 0x{cob:03X} of axis {a.name!r} is "
                    f"also used by {used[cob]}; change csp.rpdo/tpdo cob_id in "
                    f"{a.profile_path}",
                )
            used[cob] = f"a PDO of axis {a.name!r}"


def load_machine(path: str | Path) -> Machine:
    """Read and validate a machine file and the profiles it names (ProfileError on a bad one)."""
    return machine_from_dict(read_toml(path, "machine file"), str(path), Path(path).parent)
