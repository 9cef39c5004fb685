"""Setting a standard CiA 402 drive up for cyclic synchronous position, with standard objects
only: the checks before anything is written (mode 8 supported, position scaling and polarity,
a lockstep test drive where lockstep pacing is asked for), then the PDO mapping of ``[csp]``
written as CiA 301 prescribes (PDO invalid, mapping cleared, entries, count, transmission type
1, COB-ID valid; an RPDO's COB-ID without the reserved bit 30), the SYNC COB-ID, counter and
period (0x1005, 0x1019, 0x60C2 and/or 0x1006), the rated torque or current.

:func:`settings_refs` names every object this writes, so the run backs them up before and
restores them after (:mod:`canfftune.drive.settings`). Every exchange goes through the drive's
SDO policy (:mod:`canfftune.bus.sdo`).
"""

from __future__ import annotations

from dataclasses import dataclass

from ...config.csp import TYPE_BYTES, CspConfig, Direction, PdoSpec, period_value
from ...config.objects import ObjectRef
from ...drive.drive import Drive
from ...drive.settings import ABSENT, PDO_INVALID
from ...errors import DriveError, ProfileError, SdoAbort
from ..path import Reporter

MODE_CSP = 8
#: 0x6502 bits (CiA 402) and the modes they say the drive has
_MODE_BITS = {
    0: "profile position",
    1: "velocity",
    2: "profile velocity",
    3: "profile torque",
    5: "homing",
    6: "interpolated position",
    7: "cyclic synchronous position",
    8: "cyclic synchronous velocity",
    9: "cyclic synchronous torque",
}
#: a manufacturer object of the simulated test drive only: 1 = it advances one SYNC period per
#: SYNC (a lockstep test accelerator)
LOCKSTEP_DECLARATION = ObjectRef(0x2FF0, 0, "uint8")
_COMM_BASE: dict[Direction, int] = {"rpdo": 0x1400, "tpdo": 0x1800}
_MAP_BASE: dict[Direction, int] = {"rpdo": 0x1600, "tpdo": 0x1A00}
_COB_BASE: dict[Direction, int] = {"rpdo": 0x200, "tpdo": 0x180}
#: a TPDO's COB-ID bit 30: no remote request (RTR) allowed
NO_RTR = 0x40000000
#: a value the drive refuses as out of range (an intermediate combination of a value pair)
_RANGE_ABORTS = frozenset({0x06090030, 0x06090031, 0x06090032})
#: the object cannot be mapped / the PDO length is exceeded
_NOT_MAPPABLE = frozenset({0x06040041, 0x06040042})
SYNC_COB = ObjectRef(0x1005, 0, "uint32")
CYCLE_PERIOD = ObjectRef(0x1006, 0, "uint32")
SYNC_OVERFLOW = ObjectRef(0x1019, 0, "uint8")
IPOL_VALUE = ObjectRef(0x60C2, 1, "uint8")
IPOL_INDEX = ObjectRef(0x60C2, 2, "int8")


def _u32(index: int, sub: int) -> ObjectRef:
    return ObjectRef(index, sub, "uint32")


def _u8(index: int, sub: int) -> ObjectRef:
    return ObjectRef(index, sub, "uint8")


def pdo_numbers(cfg: CspConfig, direction: Direction) -> list[int]:
    """The PDOs the set-up touches: those of ``[csp]``, and 1..4 (switched off if unused:
    their frames would look like ours)."""
    specs = cfg.rpdos if direction == "rpdo" else cfg.tpdos
    return sorted({1, 2, 3, 4} | {s.number for s in specs})


def settings_refs(cfg: CspConfig, modes_ref: ObjectRef) -> list[tuple[str, ObjectRef]]:
    """Every object the set-up (and a run) writes: PDO communication and mapping parameters,
    the SYNC objects, 0x60C2, and the mode of operation ``modes_ref``."""
    refs: list[tuple[str, ObjectRef]] = []
    for direction in ("rpdo", "tpdo"):
        for n in pdo_numbers(cfg, direction):
            comm, mapping = _COMM_BASE[direction] + n - 1, _MAP_BASE[direction] + n - 1
            refs.append((f"{direction}{n}.cob_id", _u32(comm, 1)))
            refs.append((f"{direction}{n}.transmission_type", _u8(comm, 2)))
            refs.append((f"{direction}{n}.mapped", _u8(mapping, 0)))
            refs += [(f"{direction}{n}.entry{s}", _u32(mapping, s)) for s in range(1, 9)]
    refs += [
        ("sync_cob_id", SYNC_COB),
        ("communication_cycle_period", CYCLE_PERIOD),
        ("sync_counter_overflow", SYNC_OVERFLOW),
        ("interpolation_period_value", IPOL_VALUE),
        ("interpolation_period_index", IPOL_INDEX),
        ("modes_of_operation", modes_ref),
    ]
    return refs


@dataclass(frozen=True)
class Layout:
    """One PDO as mapped: its COB-ID and objects (names, in order)."""

    cob_id: int
    objects: tuple[str, ...]


@dataclass(frozen=True)
class Mapped:
    """A drive set up for CSP: the RPDO and TPDO layouts (in ``[csp]`` order; a TPDO may have
    lost an optional object the drive could not map), the rated torque [N·m] and the motor
    rated current [A] (None where not used)."""

    rpdos: tuple[Layout, ...]
    tpdos: tuple[Layout, ...]
    rated_torque_nm: float | None
    rated_current_a: float | None
    lockstep: bool

    def carries(self, name: str) -> bool:
        """Whether a TPDO carries ``name``."""
        return any(name in t.objects for t in self.tpdos)


def describe_modes(bits: int) -> str:
    """The modes a 0x6502 value names."""
    names = [m for b, m in _MODE_BITS.items() if bits & (1 << b)]
    if bits & 0xFFFF0000:
        names.append("manufacturer modes")
    return ", ".join(names) or "none"


class CspSetup:
    """Checks, then maps the PDOs and writes the SYNC settings of ``cfg`` (module docstring)."""

    def __init__(self, drive: Drive, cfg: CspConfig) -> None:
        self.d, self.cfg = drive, cfg

    def check(self) -> bool:
        """Before anything is written: mode 8 supported, lockstep only on a drive that
        declares it, the position scaling and polarity; returns whether the drive is a lockstep
        test drive."""
        self._check_mode()
        lockstep = self._declares_lockstep()
        if self.cfg.pacing == "lockstep" and not lockstep:
            raise ProfileError(
                self.d.profile.path,
                "csp.pacing",
                '= "lockstep": only a simulated test drive that declares itself one (0x2FF0 = 1) '
                f"advances per SYNC; node {self.d.node_id} runs on its own clock: use "
                '"wall_clock"',
            )
        if self.cfg.check_scaling:
            self._check_scaling()
        return lockstep

    def run(self, ui: Reporter) -> Mapped:
        """Check (:meth:`check`), map the PDOs, write the SYNC settings, read the rated
        torque or current, NMT Operational (to this node only)."""
        d, cfg = self.d, self.cfg
        lockstep = self.check()
        ui.step(
            f"configuring {len(cfg.rpdos)} RPDO(s) and {len(cfg.tpdos)} TPDO(s) for cyclic "
            f"synchronous position at {cfg.cycle_hz:g} Hz"
        )
        d.sdo.call("NMT pre-operational", lambda: self._nmt("PRE-OPERATIONAL"))
        self._switch_off_others()
        rpdos = tuple(self._map("rpdo", s, optional=()) for s in cfg.rpdos)
        tpdos = tuple(
            self._map("tpdo", s, optional=("following_error_actual", "position_demand_value"))
            for s in cfg.tpdos
        )
        self._write_sync_settings()
        torque, current = self._ratings()
        d.sdo.call("NMT start", lambda: self._nmt("OPERATIONAL"))
        return Mapped(rpdos, tpdos, torque, current, lockstep)

    # --- checks ---------------------------------------------------------------------------
    def _check_mode(self) -> None:
        try:
            modes: int | None = self.d.read_u32(
                0x6502, 0, "reading the supported drive modes (0x6502)"
            )
        except SdoAbort as err:
            if err.code not in ABSENT:
                raise
            modes = None  # not every drive has 0x6502: switching to mode 8 will tell
        if modes is not None and not modes & (1 << 7):
            raise DriveError(
                f"node {self.d.node_id} does not support cyclic synchronous position (0x6502 = "
                f"0x{modes:08X}: {describe_modes(modes)}); use a profile for one of those modes "
                "or another drive; nothing was written"
            )

    def _declares_lockstep(self) -> bool:
        try:
            return self.d.read_ref(LOCKSTEP_DECLARATION, "lockstep declaration") == 1
        except SdoAbort as err:
            if err.code not in ABSENT:
                raise
            return False

    def _optional(self, name: str) -> float | int | None:
        try:
            return self.d.read(name)
        except (SdoAbort, ProfileError) as err:
            if isinstance(err, SdoAbort) and err.code not in ABSENT:
                raise
            return None

    def _check_scaling(self) -> None:
        """Position scaling (0x608F encoder increments per motor revolution, 0x6091 gear,
        0x6092 feed constant) and polarity (0x607E) against the profile, where the drive
        has them."""
        prof = self.d.profile
        polarity = self._optional("polarity")
        if polarity is not None and int(polarity) & 0xC0:
            raise DriveError(
                f"node {self.d.node_id} inverts position/velocity (0x607E = 0x{int(polarity):02X}"
                "): the tool's signs would disagree with the torque's; set 0x607E to 0 for the "
                "run or add csp.check_scaling = false after checking the signs; nothing was "
                "written"
            )
        per_shaft_rev = self._units_per_shaft_rev()
        if per_shaft_rev is None:
            return
        want = prof.scaling.position_counts_per_rev
        if abs(per_shaft_rev - want) > 1e-6 * want:
            raise DriveError(
                f"node {self.d.node_id} counts {per_shaft_rev:g} position units per revolution "
                f"(0x608F/0x6091/0x6092), the profile {prof.path} says "
                f"scaling.position_counts_per_rev = {want:g}; fix the profile; nothing was "
                "written"
            )

    def _ratio(self, a: str, b: str) -> float | None:
        """``a / b`` of two objects the drive has, else None."""
        va, vb = self._optional(a), self._optional(b)
        if va is None or vb is None or not float(vb) > 0:
            return None
        return float(va) / float(vb)

    def _units_per_shaft_rev(self) -> float | None:
        """Position units per revolution of the axis: the feed constant (0x6092) if the drive
        has one, else encoder increments per motor revolution (0x608F) times the gear (0x6091,
        motor per shaft revolutions); None if it has neither."""
        feed = self._ratio("feed", "feed_shaft_revolutions")
        if feed is not None:
            return feed
        encoder = self._ratio("encoder_increments", "encoder_revolutions")
        if encoder is None:
            return None
        gear = self._ratio("gear_motor_revolutions", "gear_shaft_revolutions")
        return encoder * (gear if gear is not None else 1.0)

    # --- writes ---------------------------------------------------------------------------
    def _nmt(self, state: str) -> None:
        self.d.node.nmt.state = state  # canopen addresses the NMT command to this node only

    def _write(self, ref: ObjectRef, value: int, what: str) -> None:
        self.d.write_ref(ref, what, value)

    def _cob(self, direction: Direction, n: int, spec: PdoSpec | None) -> int:
        if spec is not None:
            return spec.can_id(direction, self.d.node_id)
        return _COB_BASE[direction] + 0x100 * (n - 1) + self.d.node_id

    def _switch_off_others(self) -> None:
        cfg = self.cfg
        for direction in ("rpdo", "tpdo"):
            used = {s.number for s in (cfg.rpdos if direction == "rpdo" else cfg.tpdos)}
            for n in pdo_numbers(cfg, direction):
                if n in used:
                    continue
                comm = _u32(_COMM_BASE[direction] + n - 1, 1)
                try:
                    cob = self._cob(direction, n, None) | PDO_INVALID
                    self._write(comm, cob, f"{direction}{n}.cob_id (off)")
                except SdoAbort as err:
                    if err.code not in ABSENT:
                        raise

    def _entry(self, name: str) -> int:
        ref = self.cfg.ref(self.d.profile, name)
        return ref.index << 16 | ref.subindex << 8 | TYPE_BYTES[ref.type] * 8

    def _map(self, direction: Direction, spec: PdoSpec, optional: tuple[str, ...]) -> Layout:
        """Write one PDO (module docstring); an ``optional`` object the drive cannot map is
        left out (its layout says so)."""
        objects = list(spec.objects)
        while True:
            try:
                return self._write_pdo(direction, spec, tuple(objects))
            except SdoAbort as err:
                dropped = next((o for o in objects if o in optional), None)
                if err.code not in _NOT_MAPPABLE or dropped is None:
                    raise
                objects.remove(dropped)

    def _write_pdo(self, direction: Direction, spec: PdoSpec, objects: tuple[str, ...]) -> Layout:
        n = spec.number
        comm, mapping = _COMM_BASE[direction] + n - 1, _MAP_BASE[direction] + n - 1
        cob = self._cob(direction, n, spec)
        valid = cob | (NO_RTR if direction == "tpdo" else 0)
        label = f"{direction}{n}"
        self._write(_u32(comm, 1), valid | PDO_INVALID, f"{label}.cob_id (invalid)")
        self._write(_u8(mapping, 0), 0, f"{label}.mapped (cleared)")
        for sub, name in enumerate(objects, start=1):
            self._write(_u32(mapping, sub), self._entry(name), f"{label}.entry{sub} ({name})")
        self._write(_u8(mapping, 0), len(objects), f"{label}.mapped")
        self._write(_u8(comm, 2), 1, f"{label}.transmission_type (every SYNC)")
        self._write(_u32(comm, 1), valid, f"{label}.cob_id")
        return Layout(cob, objects)

    def _try(self, ref: ObjectRef, value: int, what: str) -> bool:
        """Write if the drive has the object; False if it has not."""
        try:
            self._write(ref, value, what)
            return True
        except SdoAbort as err:
            if err.code not in ABSENT:
                raise
            return False

    def _write_sync_settings(self) -> None:
        """SYNC COB-ID, no SYNC counter, the period in every object the drive has for it
        (0x1006 is 0 while 0x1019 is written, as CiA 301 requires)."""
        cfg = self.cfg
        period_s = 1.0 / cfg.cycle_hz
        self._write(SYNC_COB, cfg.sync_cob_id, "the SYNC COB-ID (0x1005, consumer)")
        has_1006 = cfg.period_object != "interpolation_time_period" and self._try(
            CYCLE_PERIOD, 0, "the communication cycle period (0x1006) = 0 before 0x1019"
        )
        self._try(SYNC_OVERFLOW, 0, "the SYNC counter overflow (0x1019): no counter")
        written = []
        if has_1006:
            us = int(round(period_s * 1e6))
            self._write(CYCLE_PERIOD, us, f"the communication cycle period (0x1006) = {us} µs")
            written.append("0x1006")
        pv = period_value(period_s)
        if cfg.period_object != "communication_cycle_period" and pv is not None:
            value, index = pv
            what = f"the interpolation time period (0x60C2) = {value}e{index} s"
            try:
                self._write(IPOL_VALUE, value, what)
                self._write(IPOL_INDEX, index, what)
                written.append("0x60C2")
            except SdoAbort as err:
                if err.code in ABSENT:
                    pass
                elif err.code in _RANGE_ABORTS:  # the intermediate combination: other order
                    self._write(IPOL_INDEX, index, what)
                    self._write(IPOL_VALUE, value, what)
                    written.append("0x60C2")
                else:
                    raise
        if not written:
            raise DriveError(
                f"node {self.d.node_id} has neither 0x60C2 nor 0x1006 to take the SYNC period "
                f"{period_s * 1e3:g} ms (csp.period_object = {cfg.period_object!r})"
            )

    def _ratings(self) -> tuple[float | None, float | None]:
        """The rated torque [N·m] (0x6076, mN·m) and the motor rated current [A] (0x6075,
        mA) where the path needs them."""
        cfg = self.cfg
        torque = current = None
        if cfg.current_source == "torque_actual" or cfg.feedforward == "torque_offset":
            torque = self._positive("rated_torque", "0x6076", "mN·m") / 1000.0
        if cfg.current_source == "current_actual":
            current = self._positive("motor_rated_current", "0x6075", "mA") / 1000.0
        return torque, current

    def _positive(self, name: str, index: str, unit: str) -> float:
        value = float(self.d.read(name))
        if not value > 0:
            raise DriveError(
                f"the drive reports {name.replace('_', ' ')} ({index}) = {value:g} {unit}; the "
                "per mille values of CiA 402 need it > 0"
            )
        return value
