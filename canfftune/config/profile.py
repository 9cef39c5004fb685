"""Drive profiles: one TOML file describes one axis and its drive (see profiles/README.md).

Loaded with the shared table reader (:mod:`canfftune.config.tables`) into frozen dataclasses and
validated completely at load time; any problem raises :class:`~canfftune.errors.ProfileError`
naming the file, the key, the bad value and what is expected. Unknown keys are errors. SI units
inside (rad, rad/s, N·m, A, s, Hz); the TOML keys carry their unit in the name (``distance_rev``
is converted to rad on load). Drive units (counts, current counts) appear only in
:class:`Scaling`, whose factors :class:`canfftune.drive.units.DriveUnits` applies.

The ``[sim]`` table belongs to the simulated drive (``canfftune_sim``) and is not read here; the
``[csp]`` table is kept raw and validated by :func:`canfftune.config.csp.csp_config`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

from ..errors import ProfileError
from ..identify.settings import CURRENT_CHOICES, CurrentChoice
from ..planning.design import MoveSpec, design_program
from ..planning.scurve import MoveLimits
from .canopen import CanopenSettings, canopen_settings
from .objects import (
    BASIC_CHANNELS,
    CHANNEL_KINDS,
    GAIN_NAMES,
    MOTION_KINDS,
    OBJECT_TYPES,
    OPTIONAL_OBJECTS,
    RECORDER_CHANNELS,
    REQUIRED_OBJECTS,
    STANDARD_OBJECTS,
    ChannelKind,
    MotionKind,
    ObjectRef,
    RecorderChannel,
)
from .tables import Table, read_toml

#: units in which a drive may multiply Kaff (the desired acceleration)
KaffInput = Literal["counts/sample^2", "counts/s^2", "rad/s^2", "rev/s^2"]
#: units in which a drive may multiply KB (the desired velocity)
KbInput = Literal["counts/sample", "counts/s", "rad/s", "rev/s"]
#: units of the feedforward sum added to the current command
GainOutput = Literal["current_counts", "A"]
#: units of a drive's feedforward lead parameter
FfLeadUnit = Literal["cycles", "s"]
#: how the recorder stores a sample, and in which unit it records velocity
SampleType = Literal["real32", "int32"]
VelocityUnit = Literal["counts/s", "counts/sample"]
#: how the recorder lays out a sample: every channel in ``sample_type`` ("fixed"), or each
#: channel in the format chosen for it, one after the other ("packed")
Packing = Literal["fixed", "packed"]


@dataclass(frozen=True)
class Identity:
    """CiA 301 identity (0x1018) the drive must report; ``None`` fields are not checked."""

    vendor_id: int | None = None
    product_code: int | None = None
    revision: int | None = None


@dataclass(frozen=True)
class DriveSection:
    """``[drive]``: the name, the node id 1..127, the identity, the mode that plays the program
    table (0x6060) and how the axis is moved and recorded."""

    name: str
    node_id: int
    identity: Identity
    table_mode: int = -1
    motion: MotionKind = "table"


@dataclass(frozen=True)
class RecorderFormat:
    """How the drive's recorder lays out its data: sample type, velocity unit, channel bits
    (the position error only if the recorder has it), size [samples]; with ``packing`` =
    "packed" the formats it can store a channel in (name -> the code its format object takes)
    and the largest binary point of its integer formats [bits]; the trigger that records past
    the program's end. Positions (and the position error) are in position counts, currents in
    current counts."""

    sample_type: SampleType = "real32"
    velocity_unit: VelocityUnit = "counts/s"
    bits: Mapping[RecorderChannel, int] = field(
        default_factory=lambda: {name: bit for bit, name in enumerate(BASIC_CHANNELS)}
    )
    max_samples: int = 200_000
    packing: Packing = "fixed"
    formats: Mapping[ChannelKind, int] = field(default_factory=dict)
    max_fraction_bits: int = 0
    #: the recorder trigger that records the armed length also after the program ends, while
    #: the drive holds its last entry (None: the recording ends with the program)
    full_length_trigger: int | None = None


@dataclass(frozen=True)
class Scaling:
    """``[scaling]``: the factors between SI and drive units, as the profile gives them (applied
    by :class:`canfftune.drive.units.DriveUnits`): loop rate [Hz], Kt [N·m/A], current
    [counts/A], position [counts/rev], current-loop tau [s], velocity delay [s], program table
    [LSB per position count], the units the drive's gains multiply and, for a linear axis, its
    travel per motor revolution [mm/rev] (None: a rotary axis; errors shown in rad)."""

    fs_hz: float
    kt_nm_per_a: float
    current_counts_per_a: float
    position_counts_per_rev: float
    current_loop_tau_s: float
    velocity_delay_s: float
    program_lsb_per_count: float
    kaff_input: KaffInput
    kb_input: KbInput
    gain_output: GainOutput
    ff_lead_unit: FfLeadUnit = "cycles"
    lead_mm_per_rev: float | None = None


@dataclass(frozen=True)
class GainLimits:
    """Largest accepted |gain| in the drive's units (see :class:`Scaling`)."""

    kaff: float
    kb: float
    kfff: float
    kc: float


@dataclass(frozen=True)
class Limits:
    """``[limits]``: travel [rad], speed [rad/s], acceleration [rad/s²], jerk [rad/s³], current
    [A], following error [rad], the gains, and a rough inertia [kg·m²] and friction + gravity
    torque [N·m] if known (they keep a designed program within the current limit)."""

    travel_rad: float
    velocity_rad_s: float
    acceleration_rad_s2: float
    jerk_rad_s3: float
    current_a: float
    following_error_rad: float | None
    gains: GainLimits
    rough_inertia_kgm2: float | None = None
    rough_torque_nm: float = 0.0


@dataclass(frozen=True)
class Program:
    """The test program: 2-3 out-and-back segments, dwell after each move and rest at the ends
    [s], the validation move; ``designed`` when the profile has no [program]."""

    segments: tuple[MoveSpec, ...]
    dwell_s: float
    rest_s: float
    validation: MoveSpec
    designed: bool = False
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class IdentifySettings:
    """``[identify]``: filter order and cutoff [Hz], slowest kept speed [rad/s], guard [s],
    which current to fit."""

    filter_order: int
    cutoff_hz: float
    min_speed_rad_s: float
    guard_s: float
    current: CurrentChoice


@dataclass(frozen=True)
class Profile:
    """One axis and its drive, validated (module docstring)."""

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
    #: ``[canopen]``: the tool as a guest on the bus (:mod:`canfftune.config.canopen`)
    canopen: CanopenSettings = field(default_factory=CanopenSettings)


def _move(t: Table) -> MoveSpec:
    m = MoveSpec(
        distance_rad=t.distance("distance"),
        velocity_rad_s=t.positive("velocity_rad_s"),
        acceleration_rad_s2=t.positive("acceleration_rad_s2"),
        jerk_rad_s3=t.positive("jerk_rad_s3"),
    )
    t.done()
    return m


def _drive(t: Table) -> DriveSection:
    name = t.string("name")
    node_id = t.integer("node_id", 1, 127)
    ident = Identity()
    it = t.opt_table("identity")
    if it is not None:
        ident = Identity(
            *(
                it.integer(k, 0, 0xFFFFFFFF) if it.has(k) else None
                for k in ("vendor_id", "product_code", "revision")
            )
        )
        it.done(("vendor_id", "product_code", "revision"))
    mode = t.integer("table_mode", -128, 127, default=-1)
    motion = t.choice("motion", MOTION_KINDS, default="table")
    t.done()
    return DriveSection(name, node_id, ident, mode, motion)


def _scaling(t: Table) -> Scaling:
    fs = t.positive("fs_hz", 1e6)
    s = Scaling(
        fs_hz=fs,
        kt_nm_per_a=t.positive("kt_nm_per_a", 1e3),
        current_counts_per_a=t.positive("current_counts_per_a", 1e9),
        position_counts_per_rev=t.positive("position_counts_per_rev", 2.0**40),
        current_loop_tau_s=t.number("current_loop_tau_s", 0.0, 1.0),
        velocity_delay_s=t.number("velocity_delay_s", 0.0, 10.0 / fs, default=0.0),
        program_lsb_per_count=t.positive("program_lsb_per_count", 2.0**16, default=1.0),
        kaff_input=t.choice("kaff_input", get_args(KaffInput)),
        kb_input=t.choice("kb_input", get_args(KbInput)),
        gain_output=t.choice("gain_output", get_args(GainOutput), default="current_counts"),
        ff_lead_unit=t.choice("ff_lead_unit", get_args(FfLeadUnit), default="cycles"),
        lead_mm_per_rev=t.positive("lead_mm_per_rev", 1e4) if t.has("lead_mm_per_rev") else None,
    )
    t.done()
    return s


def _limits(t: Table) -> Limits:
    g = t.table("gains")
    gains = GainLimits(*(g.positive(k) for k in GAIN_NAMES))
    g.done()
    lim = Limits(
        travel_rad=t.distance("travel"),
        velocity_rad_s=t.positive("velocity_rad_s"),
        acceleration_rad_s2=t.positive("acceleration_rad_s2"),
        jerk_rad_s3=t.positive("jerk_rad_s3"),
        current_a=t.positive("current_a"),
        following_error_rad=t.opt_number("following_error_rad", 0.0, lo_open=True),
        gains=gains,
        rough_inertia_kgm2=t.opt_number("rough_inertia_kgm2", 0.0, lo_open=True),
        rough_torque_nm=t.number("rough_torque_nm", default=0.0),
    )
    t.done()
    return lim


def _program(t: Table) -> Program:
    raw = t.raw("segment")
    if not isinstance(raw, list) or not 2 <= len(raw) <= 3:
        raise t.fail(
            "segment",
            f"has {len(raw) if isinstance(raw, list) else raw!r} entries: "
            "expected 2 or 3 [[program.segment]] tables",
        )
    segs = tuple(_move(seg) for seg in t.tables("segment", 2, 3))
    v = t.table("validation")
    p = Program(segs, t.number("dwell_s", 0.0, 60.0), t.number("rest_s", 0.0, 60.0), _move(v))
    t.done()
    return p


def _designed(path: str, lim: Limits, scaling: Scaling) -> Program:
    """The program designed from the limits (profile without [program])."""
    try:
        d = design_program(
            lim.travel_rad,
            MoveLimits(lim.velocity_rad_s, lim.acceleration_rad_s2, lim.jerk_rad_s3),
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


def _identify(t: Table, fs_hz: float) -> IdentifySettings:
    s = IdentifySettings(
        filter_order=t.integer("filter_order", 1, 8),
        cutoff_hz=t.number("cutoff_hz", 0.0, 0.5 * fs_hz, lo_open=True),
        min_speed_rad_s=t.number("min_speed_rad_s", 0.0),
        guard_s=t.number("guard_s", 0.0, 10.0),
        current=t.choice("current", CURRENT_CHOICES, default="auto"),
    )
    t.done()
    return s


def _objects(t: Table, motion: MotionKind) -> dict[str, ObjectRef]:
    """The objects of ``[objects]``; a CSP profile (a standard CiA 402 drive) starts from
    :data:`STANDARD_OBJECTS` and names only what differs."""
    required = REQUIRED_OBJECTS[motion]
    out: dict[str, ObjectRef] = dict(STANDARD_OBJECTS) if motion == "csp" else {}
    for name in dict.fromkeys(required + OPTIONAL_OBJECTS):
        if not t.has(name):
            if name in required and name not in out:
                t.raw(name)  # raises "missing"
            continue
        o = t.table(name)
        out[name] = ObjectRef(
            o.integer("index", 0x1000, 0xFFFF),
            o.integer("subindex", 0, 255),
            o.choice("type", OBJECT_TYPES),
        )
        o.done()
    t.done(OPTIONAL_OBJECTS)
    _check_objects(t, out)
    return out


def _check_objects(t: Table, out: Mapping[str, ObjectRef]) -> None:
    """Each entry its own object; DOMAINs where data is, numbers where gains are."""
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


def _recorder_bits(t: Table, default: Mapping[RecorderChannel, int]) -> dict[RecorderChannel, int]:
    bits_t = t.opt_table("bits")
    if bits_t is None:
        return dict(default)
    bits = {
        name: bits_t.integer(name, 0, 31)
        for name in RECORDER_CHANNELS
        if name in BASIC_CHANNELS or bits_t.has(name)
    }
    bits_t.done()
    if len(set(bits.values())) != len(bits):
        raise t.fail("bits", f"= {bits}: each channel needs its own bit")
    return bits


def _recorder_formats(t: Table) -> dict[ChannelKind, int]:
    formats_t = t.opt_table("formats")
    if formats_t is None:
        return {}
    out = {k: formats_t.integer(k, 0, 255) for k in CHANNEL_KINDS if formats_t.has(k)}
    formats_t.done()
    if "real32" not in out:
        raise t.fail("formats", f"= {out}: needs real32 (the format of positions and errors)")
    return out


def _recorder(t: Table | None) -> RecorderFormat:
    default = RecorderFormat()
    if t is None:
        return default
    bits = _recorder_bits(t, default.bits)
    packing = t.choice("packing", get_args(Packing), default=default.packing)
    formats = _recorder_formats(t)
    if packing == "packed" and not formats:
        raise t.fail("packing", '= "packed" needs [recorder.formats] (the formats it can store)')
    r = RecorderFormat(
        sample_type=t.choice("sample_type", get_args(SampleType), default=default.sample_type),
        velocity_unit=t.choice(
            "velocity_unit", get_args(VelocityUnit), default=default.velocity_unit
        ),
        bits=bits,
        max_samples=t.integer("max_samples", 1, 2**31 - 1, default=default.max_samples),
        packing=packing,
        formats=formats,
        max_fraction_bits=t.integer("max_fraction_bits", 0, 24, default=0),
        full_length_trigger=(
            t.integer("full_length_trigger", 0, 255) if t.has("full_length_trigger") else None
        ),
    )
    t.done()
    return r


def profile_from_dict(data: Mapping[str, Any], path: str = "<profile>") -> Profile:
    """Validate a parsed TOML document (a dict) into a :class:`Profile`."""
    if "axis" in data and "drive" not in data:  # a machine file
        raise ProfileError(path, "", "this is a machine file ([[axis]] tables): use --machine")
    top = Table(path, "", dict(data))
    drive_t, scaling_t, limits_t, identify_t = (
        top.table(k) for k in ("drive", "scaling", "limits", "identify")
    )
    # a standard drive's profile may leave [objects] out (CiA 402's own objects)
    objects_t = top.opt_table("objects") or Table(path, "objects", {})
    program_t = top.opt_table("program")
    recorder_t = top.opt_table("recorder")
    canopen_t = top.opt_table("canopen")
    csp_raw = top.raw("csp", None)
    if csp_raw is not None and not isinstance(csp_raw, dict):
        raise top.fail("csp", f"= {csp_raw!r}: expected a table")
    top.raw("sim", None)  # the simulated drive's own section
    top.done()
    scaling = _scaling(scaling_t)
    drive = _drive(drive_t)
    limits = _limits(limits_t)
    objects = _objects(objects_t, drive.motion)
    recorder = _recorder(recorder_t)
    if recorder.packing == "packed" and "recorder_format" not in objects:
        raise ProfileError(
            path,
            "recorder.packing",
            '= "packed" needs objects.recorder_format (the format object of the channel at bit 0)',
        )
    return Profile(
        path=path,
        drive=drive,
        scaling=scaling,
        limits=limits,
        program=_program(program_t) if program_t is not None else _designed(path, limits, scaling),
        identify=_identify(identify_t, scaling.fs_hz),
        objects=objects,
        recorder=recorder,
        csp=csp_raw,
        canopen=canopen_settings(canopen_t),
    )


def load_profile(path: str | Path) -> Profile:
    """Read and validate a profile file; raises ProfileError with file, key and value."""
    return profile_from_dict(read_toml(path, "profile"), str(path))
