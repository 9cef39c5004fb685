"""Drive profiles: one TOML file describes one axis and its drive (see profiles/README.md).

Loaded with :mod:`tomllib` into frozen dataclasses and validated completely at load time; any
problem raises :class:`~canfftune.errors.ProfileError` naming the file, the key, the bad value and
what is expected. Unknown keys are errors. SI units inside (rad, rad/s, N·m, A, s, Hz); the TOML
keys carry their unit in the name (``distance_rev`` is converted to rad on load).

The ``[sim]`` table belongs to the simulated drive (``canfftune_sim``) and is not read here.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ProfileError
from .identify.program_design import MoveSpec, design_program

TWO_PI = 2.0 * math.pi

#: units in which a drive may multiply Kaff (the desired acceleration)
KAFF_INPUTS = ("counts/sample^2", "counts/s^2", "rad/s^2", "rev/s^2")
#: units in which a drive may multiply KB (the desired velocity)
KB_INPUTS = ("counts/sample", "counts/s", "rad/s", "rev/s")
#: units of the feedforward sum added to the current command
GAIN_OUTPUTS = ("current_counts", "A")
#: units of a drive's feedforward lead parameter
FF_LEAD_UNITS = ("cycles", "s")
CURRENT_SOURCES = ("auto", "measured", "command")
OBJECT_TYPES = ("int8", "int16", "int32", "uint8", "uint16", "uint32", "real32", "domain")
GAIN_NAMES = ("kaff", "kb", "kfff", "kc")

MOTION_KINDS = ("table", "csp")
#: objects every drive needs
BASE_OBJECTS = ("controlword", "statusword", "modes_of_operation", "error_code")
#: objects each way of moving the axis needs (``[drive] motion``)
REQUIRED_OBJECTS: dict[str, tuple[str, ...]] = {
    "table": BASE_OBJECTS
    + (
        "kaff",
        "kb",
        "kfff",
        "kc",
        "program_table",
        "program_control",
        "program_status",
        "recorder_channels",
        "recorder_length",
        "recorder_trigger",
        "recorder_control",
        "recorder_status",
        "recorder_count",
        "recorder_data",
    ),
    "csp": BASE_OBJECTS + ("target_position", "position_actual", "velocity_actual"),
}
#: every other object name the tool knows; any of them may be mapped
OPTIONAL_OBJECTS = (
    "modes_display",
    "position_actual",
    "velocity_actual",
    "store_parameters",
    "ff_lead",
    "program_position",
    "kaff",
    "kb",
    "kfff",
    "kc",
    # CiA 402 cyclic synchronous position
    "target_position",
    "velocity_offset",
    "torque_offset",
    "torque_actual",
    "rated_torque",
    "current_actual",
    "motor_rated_current",
    "following_error_window",
)


@dataclass(frozen=True)
class Identity:
    """CiA 301 identity (0x1018) the drive must report; ``None`` fields are not checked."""

    vendor_id: int | None = None
    product_code: int | None = None
    revision: int | None = None


@dataclass(frozen=True)
class DriveSection:
    name: str
    node_id: int
    identity: Identity
    #: value of modes_of_operation (0x6060) that plays the program table
    table_mode: int = -1
    #: how the axis is moved and recorded: "table" (program table + recorder) or "csp"
    motion: str = "table"


#: recorder channels the tool knows, in SI after scaling: rad, rad, rad/s, A, A
RECORDER_CHANNELS = (
    "position_demand",
    "position_actual",
    "velocity_actual",
    "current_command",
    "current_actual",
)


@dataclass(frozen=True)
class RecorderFormat:
    """How the drive's recorder lays out its data: sample type, velocity unit, channel bits.

    Positions are in position counts, currents in current counts.
    """

    sample_type: str = "real32"
    velocity_unit: str = "counts/s"
    bits: Mapping[str, int] = field(
        default_factory=lambda: {name: bit for bit, name in enumerate(RECORDER_CHANNELS)}
    )
    max_samples: int = 200_000


@dataclass(frozen=True)
class Scaling:
    """Scale factors between SI and drive units, each read once from the profile."""

    fs_hz: float
    kt_nm_per_a: float
    current_counts_per_a: float
    position_counts_per_rev: float
    current_loop_tau_s: float
    velocity_delay_s: float
    program_lsb_per_count: float
    kaff_input: str
    kb_input: str
    gain_output: str
    #: unit of the drive's feedforward lead parameter (objects.ff_lead), if it has one
    ff_lead_unit: str = "cycles"


@dataclass(frozen=True)
class GainLimits:
    """Largest accepted |gain| in the drive's units (see :class:`Scaling`)."""

    kaff: float
    kb: float
    kfff: float
    kc: float


@dataclass(frozen=True)
class Limits:
    travel_rad: float
    velocity_rad_s: float
    acceleration_rad_s2: float
    jerk_rad_s3: float
    current_a: float
    following_error_rad: float | None
    gains: GainLimits
    #: rough inertia [kg·m²] and friction + gravity torque [N·m], if known: used to keep a
    #: designed program within the current limit
    rough_inertia_kgm2: float | None = None
    rough_torque_nm: float = 0.0


@dataclass(frozen=True)
class Program:
    """The test program: 2-3 out-and-back segments, dwell after each move, rest at the ends."""

    segments: tuple[MoveSpec, ...]
    dwell_s: float
    rest_s: float
    validation: MoveSpec
    #: True when the profile has no [program] and it was designed from the limits
    designed: bool = False
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class IdentifySettings:
    filter_order: int
    cutoff_hz: float
    min_speed_rad_s: float
    guard_s: float
    current: str


@dataclass(frozen=True)
class ObjectRef:
    """One object-dictionary entry the tool touches."""

    index: int
    subindex: int
    type: str


@dataclass(frozen=True)
class Profile:
    path: str
    drive: DriveSection
    scaling: Scaling
    limits: Limits
    program: Program
    identify: IdentifySettings
    objects: Mapping[str, ObjectRef]
    recorder: RecorderFormat = field(default_factory=RecorderFormat)
    #: the raw ``[csp]`` table (validated by the CSP motion path), None if absent
    csp: Mapping[str, Any] | None = None


class _Table:
    """A TOML table being read: tracks the dotted key path and which keys were consumed."""

    def __init__(self, path: str, key: str, data: Any) -> None:
        self.path, self.key = path, key
        if not isinstance(data, dict):
            raise ProfileError(path, key, f"expected a table, got {data!r}")
        self.data: dict[str, Any] = data
        self.used: set[str] = set()

    def _name(self, key: str) -> str:
        return f"{self.key}.{key}" if self.key else key

    def fail(self, key: str, msg: str) -> ProfileError:
        return ProfileError(self.path, self._name(key), msg)

    def raw(self, key: str, default: Any = ...) -> Any:
        self.used.add(key)
        if key not in self.data:
            if default is ...:
                raise self.fail(key, "missing; add it (see profiles/README.md)")
            return default
        return self.data[key]

    def table(self, key: str) -> _Table:
        return _Table(self.path, self._name(key), self.raw(key))

    def opt_table(self, key: str) -> _Table | None:
        return self.table(key) if key in self.data else None

    def number(
        self,
        key: str,
        lo: float | None = None,
        hi: float | None = None,
        *,
        default: Any = ...,
        lo_open: bool = False,
    ) -> float:
        v = self.raw(key, default)
        if v is None:
            return None  # type: ignore[return-value]
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.fail(key, f"= {v!r}: expected a number")
        try:
            v = float(v)
        except OverflowError:
            raise self.fail(key, f"= {v!r}: far too large; expected a finite number") from None
        if not math.isfinite(v):
            raise self.fail(key, f"= {v!r}: expected a finite number")
        if lo is not None and (v < lo or (lo_open and v == lo)):
            raise self.fail(key, f"= {v!r}: expected {'>' if lo_open else '>='} {lo:g}")
        if hi is not None and v > hi:
            raise self.fail(key, f"= {v!r}: expected <= {hi:g}")
        return v

    def positive(self, key: str, hi: float | None = None, **kw: Any) -> float:
        return self.number(key, 0.0, hi, lo_open=True, **kw)

    def integer(self, key: str, lo: int, hi: int, default: Any = ...) -> int:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(key, f"= {v!r}: expected an integer {lo}..{hi}")
        if not lo <= v <= hi:
            raise self.fail(key, f"= {v!r}: expected an integer {lo}..{hi}")
        return v

    def string(self, key: str, choices: tuple[str, ...] | None = None, default: Any = ...) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str) or not v:
            raise self.fail(key, f"= {v!r}: expected a non-empty string")
        if choices is not None and v not in choices:
            raise self.fail(key, f"= {v!r}: expected one of {', '.join(choices)}")
        return v

    def distance(self, stem: str, lo_open: bool = True) -> float:
        """A length given as ``<stem>_rad`` or ``<stem>_rev`` (exactly one), in rad."""
        has_rad, has_rev = f"{stem}_rad" in self.data, f"{stem}_rev" in self.data
        if has_rad == has_rev:
            self.used.update({f"{stem}_rad", f"{stem}_rev"})
            raise self.fail(
                f"{stem}_rad",
                f"give exactly one of {self._name(stem)}_rad or {self._name(stem)}_rev",
            )
        if has_rad:
            return self.number(f"{stem}_rad", 0.0, lo_open=lo_open)
        rev = self.number(f"{stem}_rev", 0.0, lo_open=lo_open)
        if not math.isfinite(rev * TWO_PI):
            raise self.fail(f"{stem}_rev", f"= {rev!r}: far too large; expected a finite distance")
        return rev * TWO_PI

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise self.fail(
                unknown[0],
                f"unknown key (value {self.data[unknown[0]]!r}); "
                "check the spelling against profiles/README.md",
            )


def _move(t: _Table) -> MoveSpec:
    m = MoveSpec(
        distance_rad=t.distance("distance"),
        velocity_rad_s=t.positive("velocity_rad_s"),
        acceleration_rad_s2=t.positive("acceleration_rad_s2"),
        jerk_rad_s3=t.positive("jerk_rad_s3"),
    )
    t.done()
    return m


def _drive(t: _Table) -> DriveSection:
    name = t.string("name")
    node_id = t.integer("node_id", 1, 127)
    ident = Identity()
    it = t.opt_table("identity")
    if it is not None:
        ident = Identity(
            *(
                it.integer(k, 0, 0xFFFFFFFF) if k in it.data else None
                for k in ("vendor_id", "product_code", "revision")
            )
        )
        it.done()
    mode = t.integer("table_mode", -128, 127, default=-1)
    motion = t.string("motion", MOTION_KINDS, default="table")
    t.done()
    return DriveSection(name, node_id, ident, mode, motion)


def _scaling(t: _Table) -> Scaling:
    fs = t.positive("fs_hz", 1e6)
    s = Scaling(
        fs_hz=fs,
        kt_nm_per_a=t.positive("kt_nm_per_a", 1e3),
        current_counts_per_a=t.positive("current_counts_per_a", 1e9),
        position_counts_per_rev=t.positive("position_counts_per_rev", 2.0**40),
        current_loop_tau_s=t.number("current_loop_tau_s", 0.0, 1.0),
        velocity_delay_s=t.number("velocity_delay_s", 0.0, 10.0 / fs, default=0.0),
        program_lsb_per_count=t.positive("program_lsb_per_count", 2.0**16, default=1.0),
        kaff_input=t.string("kaff_input", KAFF_INPUTS),
        kb_input=t.string("kb_input", KB_INPUTS),
        gain_output=t.string("gain_output", GAIN_OUTPUTS, default="current_counts"),
        ff_lead_unit=t.string("ff_lead_unit", FF_LEAD_UNITS, default="cycles"),
    )
    t.done()
    return s


def _limits(t: _Table) -> Limits:
    g = t.table("gains")
    gains = GainLimits(*(g.positive(k) for k in GAIN_NAMES))
    g.done()
    lim = Limits(
        travel_rad=t.distance("travel"),
        velocity_rad_s=t.positive("velocity_rad_s"),
        acceleration_rad_s2=t.positive("acceleration_rad_s2"),
        jerk_rad_s3=t.positive("jerk_rad_s3"),
        current_a=t.positive("current_a"),
        following_error_rad=t.positive("following_error_rad", default=None),
        gains=gains,
        rough_inertia_kgm2=t.positive("rough_inertia_kgm2", default=None),
        rough_torque_nm=t.number("rough_torque_nm", default=0.0),
    )
    t.done()
    return lim


def _program(t: _Table) -> Program:
    raw = t.raw("segment")
    if not isinstance(raw, list) or not 2 <= len(raw) <= 3:
        raise t.fail(
            "segment",
            f"has {len(raw) if isinstance(raw, list) else raw!r} entries: "
            "expected 2 or 3 [[program.segment]] tables",
        )
    segs = tuple(_move(_Table(t.path, f"program.segment[{i}]", s)) for i, s in enumerate(raw))
    v = t.table("validation")
    p = Program(segs, t.number("dwell_s", 0.0, 60.0), t.number("rest_s", 0.0, 60.0), _move(v))
    t.done()
    return p


def _designed(path: str, lim: Limits, scaling: Scaling) -> Program:
    """The program designed from the limits (profile without [program])."""
    try:
        d = design_program(
            lim.travel_rad,
            lim.velocity_rad_s,
            lim.acceleration_rad_s2,
            lim.jerk_rad_s3,
            lim.current_a,
            scaling.kt_nm_per_a,
            lim.rough_inertia_kgm2,
            lim.rough_torque_nm,
        )
    except ValueError as err:
        raise ProfileError(
            path, "program", f"missing, and none can be designed from [limits]: {err}"
        ) from err
    return Program(d.segments, d.dwell_s, d.rest_s, d.validation, designed=True, notes=d.notes)


def _identify(t: _Table, fs_hz: float) -> IdentifySettings:
    s = IdentifySettings(
        filter_order=t.integer("filter_order", 1, 8),
        cutoff_hz=t.number("cutoff_hz", 0.0, 0.5 * fs_hz, lo_open=True),
        min_speed_rad_s=t.number("min_speed_rad_s", 0.0),
        guard_s=t.number("guard_s", 0.0, 10.0),
        current=t.string("current", CURRENT_SOURCES, default="auto"),
    )
    t.done()
    return s


def _objects(t: _Table, motion: str) -> dict[str, ObjectRef]:
    required = REQUIRED_OBJECTS[motion]
    known = dict.fromkeys(required + OPTIONAL_OBJECTS)
    out: dict[str, ObjectRef] = {}
    for name in known:
        if name not in t.data:
            if name in required:
                t.raw(name)  # raises "missing"
            continue
        o = t.table(name)
        out[name] = ObjectRef(
            o.integer("index", 0x1000, 0xFFFF),
            o.integer("subindex", 0, 255),
            o.string("type", OBJECT_TYPES),
        )
        o.done()
    t.done()
    seen: dict[tuple[int, int], str] = {}
    for name, ref in out.items():
        if (ref.index, ref.subindex) in seen:
            raise t.fail(
                name,
                f"= 0x{ref.index:04X}:{ref.subindex}: the same object as "
                f"objects.{seen[(ref.index, ref.subindex)]}; give each its own entry",
            )
        seen[(ref.index, ref.subindex)] = name
    for name in ("program_table", "recorder_data"):
        if name in out and out[name].type != "domain":
            raise t.fail(name, f'type = {out[name].type!r}: expected "domain"')
    for name in GAIN_NAMES:
        if name in out and out[name].type == "domain":
            raise t.fail(name, 'type = "domain": a gain must be a number type')
    return out


def _recorder(t: _Table | None) -> RecorderFormat:
    if t is None:
        return RecorderFormat()
    default = RecorderFormat()
    bits_t = t.opt_table("bits")
    bits = dict(default.bits)
    if bits_t is not None:
        bits = {name: bits_t.integer(name, 0, 31) for name in RECORDER_CHANNELS}
        bits_t.done()
        if len(set(bits.values())) != len(bits):
            raise t.fail("bits", f"= {bits}: each channel needs its own bit")
    r = RecorderFormat(
        sample_type=t.string("sample_type", ("real32", "int32"), default=default.sample_type),
        velocity_unit=t.string(
            "velocity_unit", ("counts/s", "counts/sample"), default=default.velocity_unit
        ),
        bits=bits,
        max_samples=t.integer("max_samples", 1, 2**31 - 1, default=default.max_samples),
    )
    t.done()
    return r


def profile_from_dict(data: Mapping[str, Any], path: str = "<profile>") -> Profile:
    """Validate a parsed TOML document (a dict) into a :class:`Profile`."""
    top = _Table(path, "", dict(data))
    drive_t, scaling_t, limits_t, identify_t, objects_t = (
        top.table(k) for k in ("drive", "scaling", "limits", "identify", "objects")
    )
    program_t = top.opt_table("program")
    recorder_t = top.opt_table("recorder")
    csp_raw = top.raw("csp", None)
    if csp_raw is not None and not isinstance(csp_raw, dict):
        raise top.fail("csp", f"= {csp_raw!r}: expected a table")
    top.raw("sim", None)  # the simulated drive's own section
    top.done()
    scaling = _scaling(scaling_t)
    drive = _drive(drive_t)
    limits = _limits(limits_t)
    return Profile(
        path=path,
        drive=drive,
        scaling=scaling,
        limits=limits,
        program=_program(program_t) if program_t is not None else _designed(path, limits, scaling),
        identify=_identify(identify_t, scaling.fs_hz),
        objects=_objects(objects_t, drive.motion),
        recorder=_recorder(recorder_t),
        csp=csp_raw,
    )


def load_profile(path: str | Path) -> Profile:
    """Read and validate a profile file; raises ProfileError with file, key and value."""
    p = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as err:
        raise ProfileError(p, "", f"cannot read the profile ({err.strerror or err})") from err
    except UnicodeDecodeError as err:
        raise ProfileError(
            p,
            "",
            f"not a UTF-8 text file ({err.reason} at byte {err.start}); a profile is TOML text",
        ) from err
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ProfileError(p, "", f"not valid TOML: {err}") from err
    return profile_from_dict(data, p)
