"""The ``[csp]`` table of a profile, validated into a frozen :class:`CspConfig`.

Used when ``[drive] motion = "csp"`` (CiA 402 cyclic synchronous position, see docs/csp.md).
Every key is optional; a bad one raises :class:`~canfftune.errors.ProfileError` naming the file,
the key (``csp.<key>``), the value and what is expected. Unknown keys are errors. The objects a
PDO carries are names from the profile's ``[objects]`` (CiA 402's own objects by default), so
the tool knows their index, subindex and type.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

from ..errors import ProfileError
from .objects import GAIN_NAMES, ObjectRef
from .profile import Profile
from .tables import Table

Pacing = Literal["wall_clock", "lockstep"]
CurrentSource = Literal["current_actual", "torque_actual"]
VelocitySource = Literal["position", "velocity_actual"]
Feedforward = Literal["drive_gains", "torque_offset"]
PeriodObject = Literal["auto", "interpolation_time_period", "communication_cycle_period"]
Direction = Literal["rpdo", "tpdo"]
HINT = "docs/csp.md"
#: bytes of each mappable object type
TYPE_BYTES = {"int8": 1, "uint8": 1, "int16": 2, "uint16": 2, "int32": 4, "uint32": 4, "real32": 4}
#: what an RPDO may carry (the tool streams these), what a TPDO may carry (the tool records)
RPDO_OBJECTS = ("target_position", "torque_offset")
TPDO_OBJECTS = (
    "position_actual",
    "velocity_actual",
    "statusword",
    "current_actual",
    "torque_actual",
    "error_code",
    "modes_display",
    "following_error_actual",
    "position_demand_value",
)
#: COB-IDs a PDO may use (the predefined connection set's PDO range)
PDO_COB_RANGE = (0x181, 0x57F)
_PDO_BASE: dict[Direction, int] = {"rpdo": 0x200, "tpdo": 0x180}
#: the planned bus load a stream may use at most by default (the rest: SDO, EMCY, heartbeat)
DEFAULT_MAX_LOAD = 0.7


@dataclass(frozen=True)
class PdoSpec:
    """One PDO the tool configures: its number (1..512), COB-ID and the objects, in order."""

    number: int
    #: None: the predefined connection set's COB-ID for the node (numbers 1..4 only)
    cob_id: int | None
    objects: tuple[str, ...]

    def can_id(self, direction: Direction, node_id: int) -> int:
        """The COB-ID on a node: the given one, or 0x180/0x200 + 0x100*(n-1) + node id."""
        if self.cob_id is not None:
            return self.cob_id
        return _PDO_BASE[direction] + 0x100 * (self.number - 1) + node_id


@dataclass(frozen=True)
class CspConfig:
    """How the CSP path streams and records. Rates in Hz, times in s.

    ``cycle_hz`` is the SYNC rate, the setpoint rate and the capture rate; the drive's loop
    rate (``scaling.fs_hz``) must be a whole multiple of it. ``pacing``: ``"wall_clock"`` (the
    SYNC is produced on absolute deadlines by the bus' periodic sender, the setpoints are sent
    right after each SYNC: any real drive), or ``"lockstep"`` (the next SYNC once the TPDOs of the
    last are in: only against a simulated drive that declares itself a lockstep test
    accelerator). ``current_source``: 0x6078 (per mille of 0x6075) or 0x6077 (per mille of
    0x6076, converted through Kt). ``velocity_source``: ``"position"`` (central difference of
    position actual) or ``"velocity_actual"`` (0x606C). ``feedforward``: ``"drive_gains"``
    writes the gain objects, ``"torque_offset"`` keeps the gains in the tool and streams 0x60B2
    (each offset is the mean torque over its SYNC period, ``offset_lead_s`` ahead; None: the
    current loop's lag). ``latency_cycles``: the setpoint-to-feedback latency used to align the
    tracking error when 0x60F4 is not recorded (None: measured). ``validation_attempts``: a
    validation whose moving part had a late setpoint is repeated up to this many runs in all.
    ``max_bus_load`` [0..1] and ``bitrate_bit_s`` (the bus' bit rate when neither
    ``--bitrate`` nor python-can's configuration gives one) bound the stream before motion.
    ``check_scaling``: compare the drive's position scaling and polarity (0x608F, 0x6091,
    0x6092, 0x607E) with the profile.
    """

    cycle_hz: float
    pacing: Pacing
    current_source: CurrentSource
    velocity_source: VelocitySource
    feedforward: Feedforward
    offset_lead_s: float | None
    latency_cycles: int | None
    tpdo_timeout_s: float
    validation_attempts: int
    max_bus_load: float
    bitrate_bit_s: int | None
    sync_cob_id: int
    period_object: PeriodObject
    check_scaling: bool
    rpdos: tuple[PdoSpec, ...]
    tpdos: tuple[PdoSpec, ...]

    def ref(self, profile: Profile, name: str) -> ObjectRef:
        """The object a PDO entry names."""
        return profile.objects[name]

    def loop_cycles_per_sync(self, profile: Profile) -> int:
        """Drive loop cycles per SYNC period."""
        return round(profile.scaling.fs_hz / self.cycle_hz)

    def frame_bytes(self, profile: Profile) -> list[int]:
        """Data bytes of the frames of one cycle: the SYNC, each RPDO, each TPDO."""
        return [0] + [
            sum(TYPE_BYTES[self.ref(profile, o).type] for o in s.objects)
            for s in (*self.rpdos, *self.tpdos)
        ]


def _pdos(
    t: Table, direction: Direction, default: tuple[PdoSpec, ...], profile: Profile
) -> tuple[PdoSpec, ...]:
    raw = t.raw(direction, None)
    if raw is None:
        specs = default
    else:
        if not isinstance(raw, list) or not raw:
            raise t.fail(direction, f"= {raw!r}: expected [[csp.{direction}]] tables")
        specs = tuple(_pdo(p) for p in t.tables(direction))
    numbers: set[int] = set()
    for i, spec in enumerate(specs):
        key = f"{direction}[{i}]"
        if spec.number in numbers:
            raise t.fail(
                f"{key}.number", f"= {spec.number}: two {direction.upper()}s with the same number"
            )
        numbers.add(spec.number)
        if spec.cob_id is None and spec.number > 4:
            raise t.fail(
                f"{key}.cob_id",
                f"missing: {direction.upper()} {spec.number} has no "
                "predefined COB-ID (only 1..4); give one",
            )
        _check_pdo_objects(t, key, direction, spec, profile)
    return specs


def _check_pdo_objects(
    t: Table, key: str, direction: Direction, spec: PdoSpec, profile: Profile
) -> None:
    """Each object may go in this kind of PDO, is mapped, is a number; at most 8 bytes."""
    allowed = RPDO_OBJECTS if direction == "rpdo" else TPDO_OBJECTS
    size = 0
    for name in spec.objects:
        if name not in allowed:
            raise t.fail(
                f"{key}.objects",
                f"= {list(spec.objects)!r}: {name!r} cannot go "
                f"in an {direction.upper()}; expected some of {', '.join(allowed)}",
            )
        ref = profile.objects.get(name)
        if ref is None:
            raise t.fail(
                f"{key}.objects",
                f"= {list(spec.objects)!r}: {name!r} is not mapped; add it to [objects]",
            )
        if ref.type not in TYPE_BYTES:
            raise t.fail(f"{key}.objects", f"{name!r} is a {ref.type}: a PDO carries numbers")
        size += TYPE_BYTES[ref.type]
    if size > 8:
        raise t.fail(
            f"{key}.objects",
            f"= {list(spec.objects)!r}: {size} bytes, a PDO "
            "carries at most 8; split them over two PDOs",
        )


def _pdo(p: Table) -> PdoSpec:
    number = p.integer("number", 1, 512)
    cob = p.integer("cob_id", *PDO_COB_RANGE) if p.has("cob_id") else None
    p.raw("cob_id", None)
    objects = p.raw("objects", None)
    if not isinstance(objects, list) or not objects or not all(isinstance(o, str) for o in objects):
        raise p.fail("objects", f"= {objects!r}: expected a non-empty list of object names")
    p.done()
    return PdoSpec(number, cob, tuple(objects))


def _placement(t: Table, cfg: CspConfig) -> None:
    """Each object the path needs is carried exactly once; nothing is carried twice."""
    need_r = ["target_position"] + (["torque_offset"] if cfg.feedforward == "torque_offset" else [])
    need_t = ["position_actual", "statusword", cfg.current_source] + (
        ["velocity_actual"] if cfg.velocity_source == "velocity_actual" else []
    )
    pairs: tuple[tuple[Direction, tuple[PdoSpec, ...], list[str]], ...] = (
        ("rpdo", cfg.rpdos, need_r),
        ("tpdo", cfg.tpdos, need_t),
    )
    for direction, specs, need in pairs:
        carried = [o for s in specs for o in s.objects]
        for name in sorted(set(carried)):
            if carried.count(name) > 1:
                raise t.fail(
                    direction, f"{name!r} is carried {carried.count(name)} times; map it in one PDO"
                )
        for name in need:
            if name not in carried:
                raise t.fail(
                    direction,
                    f"no {direction.upper()} carries {name!r}; the CSP path "
                    f"needs {', '.join(need)}",
                )
        if (
            direction == "rpdo"
            and "torque_offset" in carried
            and cfg.feedforward != "torque_offset"
        ):
            raise t.fail(
                "rpdo", "'torque_offset' is streamed only with feedforward = \"torque_offset\""
            )


def period_value(period_s: float) -> tuple[int, int] | None:
    """0x60C2 ``(value, index)`` with ``value * 10**index == period_s``, value 1..255, or None."""
    for index in range(0, -7, -1):
        value = period_s / 10.0**index
        if abs(value - round(value)) <= 1e-6 * value and 1 <= round(value) <= 255:
            return int(round(value)), index
    return None


def _check_rate(t: Table, cycle: float, profile: Profile) -> None:
    """The capture rate divides the loop rate, sits above twice the cutoff, and fits 0x60C2
    or 0x1006 (whole microseconds)."""
    fs, cutoff = profile.scaling.fs_hz, profile.identify.cutoff_hz
    ratio = fs / cycle
    if abs(ratio - round(ratio)) > 1e-9 * ratio:
        raise t.fail(
            "cycle_hz",
            f"= {cycle!r}: the drive's loop ({fs:g} Hz, scaling.fs_hz) interpolates a whole "
            f"number of its cycles per SYNC; choose {fs:g} Hz divided by a whole number",
        )
    if cycle <= 2.0 * cutoff:
        raise t.fail(
            "cycle_hz",
            f"= {cycle!r}: identification at the capture rate needs it above "
            f"twice identify.cutoff_hz ({cutoff:g} Hz)",
        )
    period_s = 1.0 / cycle
    if period_value(period_s) is None and abs(period_s * 1e6 - round(period_s * 1e6)) > 1e-6:
        raise t.fail(
            "cycle_hz",
            f"= {cycle!r}: neither 0x60C2 nor 0x1006 (whole microseconds) can express the "
            f"period {period_s:.6g} s; choose another rate",
        )


def _sources(t: Table, profile: Profile) -> tuple[CurrentSource, VelocitySource, Feedforward]:
    """What is recorded as current and velocity, and how the feedforward reaches the drive;
    each needs its objects mapped."""
    source = t.choice("current_source", get_args(CurrentSource), default="torque_actual")
    velocity = t.choice("velocity_source", get_args(VelocitySource), default="position")
    ff = t.choice("feedforward", get_args(Feedforward), default="torque_offset")
    needs = [source] + (["rated_torque"] if source == "torque_actual" else ["motor_rated_current"])
    needs += list(GAIN_NAMES) if ff == "drive_gains" else ["torque_offset", "rated_torque"]
    for name in needs:
        if name not in profile.objects:
            key = (
                "feedforward" if name in GAIN_NAMES or name == "torque_offset" else "current_source"
            )
            raise t.fail(
                key,
                f"= {ff if key == 'feedforward' else source!r}: needs "
                f"objects.{name}; add it to [objects]",
            )
    return source, velocity, ff


def _default_pdos(
    ff: Feedforward, velocity: VelocitySource, source: CurrentSource
) -> tuple[tuple[PdoSpec, ...], tuple[PdoSpec, ...]]:
    """The RPDOs and TPDOs used when ``[csp]`` names none: the setpoint (and torque offset);
    position and following error actual, statusword and the current (and velocity actual)."""
    rpdos = (
        PdoSpec(
            1, None, ("target_position",) + (("torque_offset",) if ff == "torque_offset" else ())
        ),
    )
    vel: tuple[str, ...] = ("velocity_actual",) if velocity == "velocity_actual" else ()
    tpdos = (
        PdoSpec(1, None, ("position_actual", "following_error_actual")),
        PdoSpec(2, None, ("statusword", source, *vel)),
    )
    return rpdos, tpdos


def csp_config(profile: Profile) -> CspConfig:
    """Validate ``profile.csp`` (the raw ``[csp]`` table, or None for all defaults)."""
    t = Table(profile.path, "csp", dict(profile.csp) if profile.csp is not None else {}, HINT)
    fs = profile.scaling.fs_hz
    cycle = t.number("cycle_hz", 0.0, fs, default=min(fs, 500.0), lo_open=True)
    _check_rate(t, cycle, profile)
    source, velocity, ff = _sources(t, profile)
    default_r, default_t = _default_pdos(ff, velocity, source)
    latency = t.raw("latency_cycles", "auto")
    if latency != "auto":
        latency = t.integer("latency_cycles", 0, 16)
    bitrate = t.integer("bitrate_bit_s", 1000, 1_000_000) if t.has("bitrate_bit_s") else None
    t.raw("bitrate_bit_s", None)
    cfg = CspConfig(
        cycle_hz=cycle,
        pacing=t.choice("pacing", get_args(Pacing), default="wall_clock"),
        current_source=source,
        velocity_source=velocity,
        feedforward=ff,
        offset_lead_s=t.opt_number("offset_lead_s", 0.0, 0.1),
        latency_cycles=None if latency == "auto" else int(latency),
        tpdo_timeout_s=t.number("tpdo_timeout_s", 0.0, 10.0, default=0.05, lo_open=True),
        validation_attempts=t.integer("validation_attempts", 1, 10, default=3),
        max_bus_load=t.number("max_bus_load", 0.0, 1.0, default=DEFAULT_MAX_LOAD, lo_open=True),
        bitrate_bit_s=bitrate,
        sync_cob_id=t.integer("sync_cob_id", 0x01, 0x7FF, default=0x80),
        period_object=t.choice("period_object", get_args(PeriodObject), default="auto"),
        check_scaling=t.boolean("check_scaling", default=True),
        rpdos=_pdos(t, "rpdo", default_r, profile),
        tpdos=_pdos(t, "tpdo", default_t, profile),
    )
    t.done()
    _placement(t, cfg)
    _check_objects(t, cfg, profile)
    return cfg


def _check_objects(t: Table, cfg: CspConfig, profile: Profile) -> None:
    """Velocity in counts/s, integer positions, and each PDO its own COB-ID."""
    if profile.recorder.velocity_unit != "counts/s":
        raise ProfileError(
            profile.path,
            "recorder.velocity_unit",
            f"= {profile.recorder.velocity_unit!r}: the CSP path records velocity "
            "actual (0x606C) in counts/s",
        )
    for name in ("target_position", "position_actual", "velocity_actual"):
        if not profile.objects[name].type.startswith(("int", "uint")):
            raise ProfileError(
                profile.path,
                f"objects.{name}",
                f"type = {profile.objects[name].type!r}: the CSP path needs an integer",
            )
    seen: dict[int, str] = {}
    for direction, specs in (("rpdo", cfg.rpdos), ("tpdo", cfg.tpdos)):
        for s in specs:
            cob = s.cob_id
            if cob is None:
                continue
            if cob in seen or cob == cfg.sync_cob_id:
                raise t.fail(
                    direction,
                    f"COB-ID 0x{cob:03X} is used twice (also by "
                    f"{seen.get(cob, 'the SYNC')}); give each PDO its own",
                )
            seen[cob] = direction
