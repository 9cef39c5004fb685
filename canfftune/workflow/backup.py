"""Backups of a drive's gains: the file format, reading it back, and restoring it.

Format 2 (what ``tune`` writes) is self-contained, so ``canfftune restore BACKUP.json`` needs
no profile and works from any folder::

    {"canfftune_backup": 2, "created": "...", "drive": "paper-axis", "node_id": 1,
     "identity": {"vendor_id": 3247, "product_code": 16707841, "revision": 65536},
     "bus": {"interface": "socketcan", "channel": "can0", "bitrate": 500000},   # optional hint
     "profile": "/abs/path/paper-axis.toml",                                    # reference only
     "objects": [{"name": "kaff", "index": 8193, "subindex": 1, "type": "real32",
                  "value": 40.0}, ...],
     "settings": [{"name": "rpdo1.cob_id", "index": 5120, "subindex": 1, "type": "uint32",
                   "value": 513}, ...],                                   # optional
     "run_settings": [{"name": "heartbeat_consumer", "index": 4118, "subindex": 1,
                       "type": "uint32", "value": 0}, ...]}                     # optional

``objects`` are the gains; ``settings`` the other drive settings the run changes for its
duration (PDO mapping, SYNC objects, mode of operation, ...), restored first and in CiA 301's
order (:mod:`canfftune.drive.settings`); ``run_settings`` the heartbeat supervision the run
sets (0x1016:n, 0x6007, 0x1017, :mod:`canfftune.drive.supervision`), as the drive had them.
The run writes all of them back on every way out, and ``restore`` writes them back too (after
a run that was killed).

Format 1 (earlier versions) keyed the objects by name and named a profile (a path relative to
where the run started); it is still read, and needs a profile.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from ..config.objects import OBJECT_TYPES, TUNED_NAMES, ObjectRef
from ..config.profile import Profile
from ..drive.node import DriveNode
from ..drive.objects import same_value
from ..drive.settings import Setting, restore_settings
from ..drive.supervision import SETTING_NAMES
from ..errors import BackupError, DriveError
from . import interrupts

#: the format ``tune`` writes
BACKUP_VERSION = 2
#: the objects a backup may hold: the feedforward gains and the lead
BACKUP_NAMES = TUNED_NAMES
_INT_RANGES = {
    "int8": (-(2**7), 2**7 - 1),
    "int16": (-(2**15), 2**15 - 1),
    "int32": (-(2**31), 2**31 - 1),
    "uint8": (0, 2**8 - 1),
    "uint16": (0, 2**16 - 1),
    "uint32": (0, 2**32 - 1),
}


@dataclass(frozen=True)
class BackupObject:
    """One backed-up object: its name, where it lives, and its value (drive units)."""

    name: str
    ref: ObjectRef
    value: float | int


@dataclass(frozen=True)
class Backup:
    """A backup file, validated. ``profile`` is the path format 1 names (None in format 2
    unless given for reference), ``bus`` the optional hint of where the drive was."""

    path: str
    version: int
    node_id: int
    identity: tuple[int, int, int]
    objects: tuple[BackupObject, ...]
    profile: str | None = None
    bus: Mapping[str, Any] | None = None
    settings: tuple[Setting, ...] = ()
    run_settings: tuple[BackupObject, ...] = ()

    def values(self) -> dict[str, float | int]:
        """The backed-up values by object name."""
        return {o.name: o.value for o in self.objects}


def _fail(path: str, message: str) -> BackupError:
    return BackupError(f"{path}: cannot use this backup ({message})")


def _int_field(path: str, doc: Mapping[str, Any], key: str, lo: int, hi: int) -> int:
    v = doc.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise _fail(path, f"{key} = {v!r}: expected an integer {lo}..{hi}")
    return v


def _value(path: str, name: str, ref: ObjectRef, v: Any) -> float | int:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise BackupError(f"{path}: backup object {name!r} holds {v!r}, not a {ref.type} value")
    if ref.type == "real32":
        if not math.isfinite(float(v)):
            raise BackupError(f"{path}: backup object {name!r} holds {v!r}, not a finite value")
        return v
    lo, hi = _INT_RANGES.get(ref.type, (0, -1))
    if not isinstance(v, int) or not lo <= v <= hi:
        raise BackupError(f"{path}: backup object {name!r} holds {v!r}, not a {ref.type} value")
    return v


def _object(path: str, name: Any, o: Any, names: tuple[str, ...] = BACKUP_NAMES) -> BackupObject:
    """One entry of ``objects`` (format 1: ``name`` is its key), or of ``run_settings``."""
    if not isinstance(name, str) or name not in names or not isinstance(o, Mapping):
        raise BackupError(
            f"{path}: backup object {name!r} ({o!r}) is not a "
            f"{'gain' if names == BACKUP_NAMES else 'run setting'} (expected one of "
            f"{', '.join(names)} with index, subindex, type and value); refusing"
        )
    return _entry(path, name, o)


def _setting(path: str, o: Any) -> Setting:
    """One entry of ``settings``."""
    name = o.get("name") if isinstance(o, Mapping) else None
    if not isinstance(name, str) or not name:
        raise BackupError(f"{path}: backup setting {o!r} has no name; refusing")
    e = _entry(path, name, o)
    return Setting(e.name, e.ref, e.value)


def _entry(path: str, name: str, o: Mapping[str, Any]) -> BackupObject:
    """Index, subindex, numeric type and value of one entry."""
    index, sub, typ = o.get("index"), o.get("subindex"), o.get("type")
    if (
        isinstance(index, bool)
        or not isinstance(index, int)
        or not 0x1000 <= index <= 0xFFFF
        or isinstance(sub, bool)
        or not isinstance(sub, int)
        or not 0 <= sub <= 255
        or typ not in OBJECT_TYPES
        or typ == "domain"
    ):
        raise BackupError(
            f"{path}: backup object {name!r} ({o!r}) has no valid index, subindex and "
            "numeric type; refusing"
        )
    ref = ObjectRef(index, sub, next(t for t in OBJECT_TYPES if t == typ))
    return BackupObject(name, ref, _value(path, name, ref, o.get("value")))


def _objects(path: str, raw: Any, version: int) -> tuple[BackupObject, ...]:
    if version == 1:
        if not isinstance(raw, Mapping) or not raw:
            raise _fail(path, "it holds no objects")
        items: Sequence[tuple[Any, Any]] = list(raw.items())
    else:  # a drive whose gains live in the tool (torque offsets) has only settings
        if not isinstance(raw, list):
            raise _fail(path, "it holds no objects")
        items = [(o.get("name") if isinstance(o, Mapping) else None, o) for o in raw]
    objs = tuple(_object(path, name, o) for name, o in items)
    names = [o.name for o in objs]
    if len(set(names)) != len(names):
        raise _fail(path, f"an object appears twice in {names}")
    return objs


def backup_from_dict(doc: Any, path: str = "<backup>") -> Backup:
    """Validate a parsed backup document (format 1 or 2)."""
    if not isinstance(doc, Mapping) or doc.get("canfftune_backup") not in (1, 2):
        raise _fail(path, "not a canfftune backup file")
    version = int(doc["canfftune_backup"])
    ident = doc.get("identity")
    if not isinstance(ident, Mapping):
        raise _fail(path, f"identity = {ident!r}: expected vendor_id, product_code, revision")
    identity = tuple(
        _int_field(path, ident, k, 0, 0xFFFFFFFF) for k in ("vendor_id", "product_code", "revision")
    )
    profile = doc.get("profile")
    bus = doc.get("bus")
    raw_settings = doc.get("settings", [])
    if not isinstance(raw_settings, list):
        raise _fail(path, f"settings = {raw_settings!r}: expected a list")
    settings = doc.get("run_settings", [])
    if not isinstance(settings, list):
        raise _fail(path, f"run_settings = {settings!r}: expected a list")
    run_settings = tuple(
        _object(path, o.get("name") if isinstance(o, Mapping) else None, o, SETTING_NAMES)
        for o in settings
    )
    if not raw_settings and not run_settings and not doc.get("objects"):
        raise _fail(path, "it holds no objects")
    return Backup(
        path=path,
        version=version,
        node_id=_int_field(path, doc, "node_id", 1, 127),
        identity=(identity[0], identity[1], identity[2]),
        objects=_objects(path, doc.get("objects"), version),
        profile=profile if isinstance(profile, str) and profile else None,
        bus=bus if isinstance(bus, Mapping) else None,
        settings=tuple(_setting(path, o) for o in raw_settings),
        run_settings=run_settings,
    )


def read_backup(path: str | Path) -> Backup:
    """Read and validate a backup file; BackupError naming the file otherwise."""
    p = str(path)
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as err:
        raise _fail(p, err.strerror or str(err)) from err
    except (ValueError, UnicodeDecodeError) as err:
        raise _fail(p, f"not JSON: {err}") from err
    return backup_from_dict(doc, p)


def check_against(backup: Backup, profile: Profile) -> None:
    """Refuse a backup whose node or objects the profile maps differently."""
    if profile.drive.node_id != backup.node_id:
        raise BackupError(
            f"{backup.path} is from node {backup.node_id}, the profile {profile.path} "
            f"addresses node {profile.drive.node_id}"
        )
    for o in backup.objects:
        ref = profile.objects.get(o.name)
        if ref is None or ref != o.ref:
            raise BackupError(
                f"{backup.path}: backup object {o.name!r} (0x{o.ref.index:04X}:{o.ref.subindex} "
                f"{o.ref.type}) is not a gain the profile's [objects] maps the same way; refusing"
            )


def backup_document(
    profile: Profile,
    identity: tuple[int, int, int],
    values: Mapping[str, float | int],
    bus: Mapping[str, Any] | None = None,
    settings: Sequence[Setting] = (),
    run_settings: Sequence[Mapping[str, Any]] | None = None,
) -> dict[str, Any]:
    """A self-contained backup (format 2, module docstring) of ``values`` (drive units) and
    ``settings`` read from the drive of ``profile`` with ``identity``; ``bus`` is kept as a
    hint, ``run_settings`` (name, index, subindex, type, value) are the supervision objects the
    run sets for its duration."""
    doc: dict[str, Any] = {
        "canfftune_backup": BACKUP_VERSION,
        "created": datetime.now(UTC).isoformat(),
        "profile": str(Path(profile.path).resolve()),
        "drive": profile.drive.name,
        "node_id": profile.drive.node_id,
        "identity": {
            "vendor_id": identity[0],
            "product_code": identity[1],
            "revision": identity[2],
        },
        "objects": [
            {
                "name": n,
                "index": profile.objects[n].index,
                "subindex": profile.objects[n].subindex,
                "type": profile.objects[n].type,
                "value": v,
            }
            for n, v in values.items()
        ],
    }
    if settings:
        doc["settings"] = [
            {
                "name": st.name,
                "index": st.ref.index,
                "subindex": st.ref.subindex,
                "type": st.ref.type,
                "value": st.value,
            }
            for st in settings
        ]
    if bus:
        doc["bus"] = dict(bus)
    if run_settings:
        doc["run_settings"] = [dict(o) for o in run_settings]
    return doc


def restore_backup(node: DriveNode, backup: Backup) -> dict[str, float | int]:
    """Write a backup's values back after the identity check, and read them back; returns
    what was written. Raises DriveError if the node is another or does not take a value.
    Once the first value is written, a Ctrl-C waits until all are (never half a set)."""
    got = node.identity()
    if tuple(got) != tuple(backup.identity):
        raise DriveError(
            f"node {backup.node_id} reports identity "
            f"{tuple(hex(x) for x in got)}, the backup was taken from "
            f"{tuple(hex(x) for x in backup.identity)}; refusing"
        )
    with interrupts.deferred():
        failed = restore_settings(node, backup.settings)
        for o in backup.objects:
            node.write_ref(o.ref, o.name, o.value)
        for o in backup.run_settings:  # the consumer entry first: written back in that order
            if o.name == "heartbeat_consumer" and o.value:
                node.write_ref(o.ref, o.name, 0)  # CiA 301: an entry in use changes through 0
            node.write_ref(o.ref, o.name, o.value)
    if failed:
        raise DriveError(f"settings not restored: {'; '.join(failed)}")
    back = {o.name: node.read_ref(o.ref, o.name) for o in backup.objects}
    for o in backup.objects:
        if not same_value(back[o.name], o.value):
            back[o.name] = node.read_ref(o.ref, o.name)  # a drive may apply a write late
    bad = [o for o in backup.objects if not same_value(back[o.name], o.value)]
    if bad:
        raise DriveError(
            f"{bad[0].name} reads back {back[bad[0].name]!r}, the backup holds {bad[0].value!r}"
        )
    return backup.values()
