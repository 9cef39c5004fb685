"""Multi-axis machines: several axes on one bus, tuned one after another (docs/machine.md).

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
:class:`MachineAxis`) and every profile with it; :func:`run_machine` runs one
:class:`~canfftune.tune.Run` per axis. Only axes in the same ``independent`` group ever move at
the same time (at most one CSP axis per group: a bus has one SYNC producer). A failing axis is
made safe by its Run (stopped, disabled, gains restored); the others are then left untouched
(``on_failure = "stop"``) or tuned (``"continue"``), and every outcome says which.

:func:`scan_bus` lists the nodes that answer on a bus with their identity (0x1018) and
:func:`fitting_profiles` the profiles whose identity they match.
"""

from __future__ import annotations

import dataclasses
import struct
import threading
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import canopen
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from .csp import CspPath, StreamStats, make_drive
from .csp_config import csp_config
from .errors import CanfftuneError, Interrupted, ProfileError
from .motion import Reporter, make_path
from .profile import Profile, load_profile
from .tune import Run, TuneFailed, TuneOptions, TuneResult

ON_FAILURE = ("stop", "continue")
TUNED, DRY_RUN, FAILED, UNTOUCHED = "tuned", "dry-run", "failed", "untouched"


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
    path: str
    name: str
    on_failure: str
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


def _fail(path: str, key: str, msg: str) -> ProfileError:
    return ProfileError(path, key, msg)


def _reserved_ids(node_id: int) -> set[int]:
    """COB-IDs a node uses besides its PDOs: EMCY, SDO both ways, heartbeat."""
    return {0x80 + node_id, 0x580 + node_id, 0x600 + node_id, 0x700 + node_id}


def _pdo_ids(axis: MachineAxis) -> list[int]:
    if axis.profile.drive.motion != "csp":
        return []
    cfg = csp_config(axis.profile)
    return [
        s.can_id(d, axis.node_id)
        for d, specs in (("rpdo", cfg.rpdos), ("tpdo", cfg.tpdos))
        for s in specs
    ]


def machine_from_dict(data: Mapping[str, Any], path: str, base: Path) -> Machine:
    """Validate a parsed machine file; profile paths are relative to ``base``."""
    known = {"machine", "axis"}
    for key in data:
        if key not in known:
            raise _fail(
                path, key, f"unknown table (value {data[key]!r}); expected [machine] and [[axis]]"
            )
    head = data.get("machine", {})
    if not isinstance(head, Mapping):
        raise _fail(path, "machine", f"= {head!r}: expected a table")
    for key in head:
        if key not in ("name", "on_failure"):
            raise _fail(path, f"machine.{key}", f"unknown key (value {head[key]!r})")
    name = head.get("name", Path(path).stem)
    if not isinstance(name, str) or not name:
        raise _fail(path, "machine.name", f"= {name!r}: expected a non-empty string")
    on_failure = head.get("on_failure", "stop")
    if on_failure not in ON_FAILURE:
        raise _fail(
            path, "machine.on_failure", f"= {on_failure!r}: expected one of {', '.join(ON_FAILURE)}"
        )
    raw = data.get("axis")
    if not isinstance(raw, list) or not raw:
        raise _fail(path, "axis", f"= {raw!r}: expected one or more [[axis]] tables")
    axes = [_axis(path, base, i, a) for i, a in enumerate(raw)]
    _check_axes(path, axes)
    return Machine(path, name, str(on_failure), tuple(axes))


def _axis(path: str, base: Path, i: int, a: Any) -> MachineAxis:
    key = f"axis[{i}]"
    if not isinstance(a, Mapping):
        raise _fail(path, key, f"= {a!r}: expected a table")
    for k in a:
        if k not in ("name", "profile", "node_id", "independent"):
            raise _fail(
                path,
                f"{key}.{k}",
                f"unknown key (value {a[k]!r}); expected name, profile, node_id, independent",
            )
    name = a.get("name")
    if (
        not isinstance(name, str)
        or not name
        or not name.replace("-", "").replace("_", "").isalnum()
    ):
        raise _fail(
            path,
            f"{key}.name",
            f"= {name!r}: expected a name of letters, digits, - "
            "and _ (it names the axis' output folder)",
        )
    prof_raw = a.get("profile")
    if not isinstance(prof_raw, str) or not prof_raw:
        raise _fail(path, f"{key}.profile", f"= {prof_raw!r}: expected the path of a profile")
    prof_path = Path(prof_raw) if Path(prof_raw).is_absolute() else base / prof_raw
    if not prof_path.is_file():
        raise _fail(path, f"{key}.profile", f"= {prof_raw!r}: no such file ({prof_path})")
    profile = load_profile(prof_path)
    node_id = a.get("node_id", profile.drive.node_id)
    if isinstance(node_id, bool) or not isinstance(node_id, int) or not 1 <= node_id <= 127:
        raise _fail(path, f"{key}.node_id", f"= {node_id!r}: expected an integer 1..127")
    group = a.get("independent")
    if group is not None and (not isinstance(group, str) or not group):
        raise _fail(path, f"{key}.independent", f"= {group!r}: expected a group name")
    profile = dataclasses.replace(
        profile, drive=dataclasses.replace(profile.drive, node_id=node_id)
    )
    if profile.drive.motion == "csp":
        csp_config(profile)  # refuse a bad [csp] before anything moves
    return MachineAxis(name, prof_path, node_id, profile, group)


def _check_axes(path: str, axes: Sequence[MachineAxis]) -> None:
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
    for group in {a.group for a in axes if a.group is not None}:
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
    used: dict[int, str] = {}
    for a in axes:
        for cob in _reserved_ids(a.node_id):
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
    p = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as err:
        raise ProfileError(p, "", f"cannot read the machine file ({err.strerror or err})") from err
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ProfileError(p, "", f"not valid TOML: {err}") from err
    return machine_from_dict(data, p, Path(path).parent)


# --- running ------------------------------------------------------------------------------
@dataclass(frozen=True)
class AxisOutcome:
    """What happened to one axis."""

    axis: MachineAxis
    status: str
    result: TuneResult | None = None
    #: the one-line error (failed), or why it was not run (untouched)
    error: str | None = None
    exit_code: int = 0
    csp: tuple[StreamStats, ...] = ()
    out_dir: Path | None = None
    #: the files written (trace, backup, ...), also for a failed axis
    files: Mapping[str, str] = dataclasses.field(default_factory=dict)


#: ``(axis, alone) -> Reporter``: ``alone`` is False while other axes move at the same time
ReporterFactory = Callable[[MachineAxis, bool], Reporter]


class _Cancellable:
    """A Reporter that raises Interrupted at its next step or progress once cancelled (how a
    Ctrl-C reaches the runs of a group, which run in threads)."""

    def __init__(self, inner: Reporter, cancel: threading.Event) -> None:
        self.inner, self.cancel = inner, cancel

    def _check(self) -> None:
        if self.cancel.is_set():
            raise Interrupted("interrupted")

    def step(self, text: str) -> None:
        self._check()
        self.inner.step(text)

    def progress(self, label: str, total: float, unit: str) -> Callable[[float, float], None]:
        cb = self.inner.progress(label, total, unit)

        def update(done: float, total: float) -> None:
            self._check()
            cb(done, total)

        return update

    def end_progress(self) -> None:
        self.inner.end_progress()


def _run_axis(
    axis: MachineAxis,
    net: canopen.Network,
    opts: TuneOptions,
    ui: Reporter,
    confirm: Callable[[str], bool] | None,
) -> AxisOutcome:
    out = opts.out_dir / axis.name
    axis_opts = dataclasses.replace(opts, out_dir=out)
    path = run = None
    try:
        drive = make_drive(net, axis.profile)
        path = make_path(
            drive, axis_opts.poll_s, axis_opts.timeout_factor, axis_opts.timeout_margin_s
        )
        ask = None if confirm is None else (lambda text: confirm(f"[{axis.name}] {text}"))
        run = Run(drive, axis_opts, ui, ask, path=path)
        res = run.execute()
    except TuneFailed as err:
        return AxisOutcome(
            axis,
            FAILED,
            None,
            str(err),
            err.exit_code,
            _stats(path),
            out,
            dict(run.files) if run is not None else {},
        )
    except CanfftuneError as err:  # before the run touched anything (e.g. a [csp] problem)
        return AxisOutcome(
            axis, FAILED, None, f"{err}; drive left untouched", err.exit_code, _stats(path), out
        )
    status = DRY_RUN if res.outcome is None else TUNED
    return AxisOutcome(axis, status, res, None, 0, _stats(path), out, dict(res.files))


def _stats(path: object) -> tuple[StreamStats, ...]:
    return tuple(path.stats) if isinstance(path, CspPath) else ()


def run_machine(
    machine: Machine,
    net: canopen.Network,
    opts: TuneOptions,
    reporter: ReporterFactory,
    confirm: Callable[[str], bool] | None = None,
) -> tuple[AxisOutcome, ...]:
    """Tune every axis on ``net`` (batch by batch, see :meth:`Machine.batches`); each axis
    writes into ``opts.out_dir / axis.name``. Never raises for one axis' failure: the outcome
    says it. Ctrl-C stops the machine (the running axes are made safe, the rest untouched)."""
    outcomes: dict[str, AxisOutcome] = {}
    stop_reason: str | None = None
    for batch in machine.batches():
        if stop_reason is not None:
            for axis in batch:
                outcomes[axis.name] = AxisOutcome(axis, UNTOUCHED, error=stop_reason)
            continue
        if len(batch) == 1:
            results = [_run_axis(batch[0], net, opts, reporter(batch[0], True), confirm)]
        else:
            results = _run_group(batch, net, opts, reporter, confirm)
        for r in results:
            outcomes[r.axis.name] = r
        failed = [r for r in results if r.status == FAILED]
        interrupted = [r for r in failed if r.exit_code > 128]
        if interrupted or (failed and machine.on_failure == "stop"):
            names = ", ".join(r.axis.name for r in failed)
            stop_reason = (
                f"not run: interrupted during {names}"
                if interrupted
                else f'not run: axis {names} failed (on_failure = "stop")'
            )
    return tuple(outcomes[a.name] for a in machine.axes)


def _run_group(
    batch: Sequence[MachineAxis],
    net: canopen.Network,
    opts: TuneOptions,
    reporter: ReporterFactory,
    confirm: Callable[[str], bool] | None,
) -> list[AxisOutcome]:
    """Independent axes at the same time, one thread each."""
    cancel = threading.Event()
    results: dict[str, AxisOutcome] = {}

    def work(axis: MachineAxis) -> None:
        ui = _Cancellable(reporter(axis, False), cancel)
        results[axis.name] = _run_axis(axis, net, opts, ui, None if confirm is None else confirm)

    threads = [
        threading.Thread(target=work, args=(a,), name=f"canfftune-axis-{a.name}") for a in batch
    ]
    for t in threads:
        t.start()
    try:
        for t in threads:
            while t.is_alive():
                t.join(0.1)
    except KeyboardInterrupt:
        cancel.set()
        for t in threads:
            t.join()
    return [results[a.name] for a in batch]


# --- scanning ------------------------------------------------------------------------------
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


def _read_u32(node: canopen.RemoteNode, index: int, sub: int) -> int | None:
    try:
        data = bytes(node.sdo.upload(index, sub))
    except (SdoAbortedError, SdoCommunicationError):
        return None
    return struct.unpack_from("<I", data.ljust(4, b"\0"))[0]


def scan_bus(
    net: canopen.Network, wait_s: float = 0.5, sdo_timeout_s: float = 0.3, limit: int = 127
) -> list[NodeInfo]:
    """Ask every node id 1..``limit`` (canopen's NodeScanner: an SDO read of 0x1000), wait
    ``wait_s`` [s] for answers (counted per node id, see :attr:`NodeInfo.answers`), then read
    each responder's identity by SDO."""
    already = set(net.scanner.nodes)
    net.scanner.reset()
    with _AnswerCounter(net, limit) as counter:
        net.scanner.search(limit)
        threading.Event().wait(wait_s)  # the answers arrive on the notifier thread
    found = sorted(set(net.scanner.nodes) | already)
    out = []
    for node_id in found:
        if node_id in net.nodes:  # a node this network already talks to
            continue
        node = canopen.RemoteNode(node_id, canopen.ObjectDictionary())
        net.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = sdo_timeout_s
        try:
            name: str | None
            try:
                name = bytes(node.sdo.upload(0x1008, 0)).decode("latin-1").rstrip("\0")
            except (SdoAbortedError, SdoCommunicationError):
                name = None
            vendor, product, revision, serial = (_read_u32(node, 0x1018, s) for s in range(1, 5))
            out.append(
                NodeInfo(
                    node_id,
                    _read_u32(node, 0x1000, 0),
                    vendor,
                    product,
                    revision,
                    serial,
                    name,
                    counter.counts.get(node_id, 1),
                )
            )
        finally:
            del net[node_id]
    return out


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
                doc = tomllib.loads(f.read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
                doc = {}
            if "axis" not in doc and "machine" not in doc:  # a machine file is no profile
                problems.append(str(err))
    return profiles, problems
