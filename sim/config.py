"""The simulated hardware, read from a profile's ``[sim]`` table (docs/drive-interface.md).

The ``[sim]`` table describes what the simulated drive *is*; it is deliberately separate from
``[scaling]`` (what the tool *believes*), and it is parsed here with the sim's own code.

Every key is optional; a missing key takes the paper axis' value (Alekseev & Tyutikov 2021,
table 2, the "paper axis" column of the contract) or the default the contract states:

- ``mf_neg_nm`` defaults to ``mf_nm`` (symmetric Coulomb friction);
- ``ms_nm`` (breakaway friction) defaults to ``mf_nm``. The static excess ``ms_nm - mf_nm``
  (>= 0) is added to the Coulomb friction of *each* direction, so with ``mf_neg_nm`` set and
  ``ms_nm`` unset the static friction equals the kinetic one in both directions;
- ``stribeck_speed_rad_s`` unset: no Stribeck curve (a static/kinetic step if ``ms_nm > mf_nm``);
- identity (``vendor_id``, ``product_code``, ``revision``, ``serial``) defaults to
  ``[drive.identity]`` (serial 0 if absent there too), the node id comes from ``[drive].node_id``.

Unknown keys and bad values raise :class:`ValueError` naming the file, the key and the value.
:class:`SimConfig` is frozen; derive variants with :func:`dataclasses.replace`, which validates
again.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: units the drive may multiply Kaff by (DesAcc) and KB by (DesVel)
KAFF_INPUTS = ("counts/sample^2", "counts/s^2", "rad/s^2", "rev/s^2")
KB_INPUTS = ("counts/sample", "counts/s", "rad/s", "rev/s")

_U32_MAX = 0xFFFF_FFFF


@dataclass(frozen=True)
class SimConfig:
    """The simulated axis and drive, SI units unless the name says otherwise.

    Defaults are the paper's axis. ``source`` names where the values came from (a file path or
    ``"<dict>"``) and is used in error messages.
    """

    # mechanics
    j_kgm2: float = 0.001
    b_nms_per_rad: float = 0.02
    mf_nm: float = 0.5
    mf_neg_nm: float | None = None
    ms_nm: float | None = None
    stribeck_speed_rad_s: float | None = None
    ma_nm: float = 1.0
    # motor, current loop, sensors
    kt_nm_per_a: float = 0.5
    current_loop_tau_s: float = 0.0008
    current_limit_a: float = 30.0
    current_noise_a: float = 0.0
    current_counts_per_a: float = 1000.0
    position_counts_per_rev: int = 10000
    quantise_encoder: bool = False
    # drive
    fs_hz: float = 2500.0
    kp: float = 0.75
    ki_per_s: float = 26.0
    kd_s: float = 0.433
    following_error_counts: float = 100000.0
    kaff_input: str = "counts/sample^2"
    kb_input: str = "counts/sample"
    program_lsb_per_count: int = 256
    program_max_samples: int = 200_000
    recorder_max_samples: int = 200_000
    seed: int = 1
    # identity (CiA 301 0x1018) and bus address
    vendor_id: int = 0
    product_code: int = 0
    revision: int = 0
    serial: int = 0
    node_id: int = 1
    source: str = "<defaults>"

    def __post_init__(self) -> None:
        for name in _POSITIVE:
            _check_number(self, name, minimum=0.0, strict=True)
        for name in _NON_NEGATIVE:
            _check_number(self, name, minimum=0.0, strict=False)
        _check_number(self, "ma_nm", minimum=None, strict=False)
        for name in ("mf_neg_nm", "ms_nm"):
            if getattr(self, name) is not None:
                _check_number(self, name, minimum=0.0, strict=False)
        if self.stribeck_speed_rad_s is not None:
            _check_number(self, "stribeck_speed_rad_s", minimum=0.0, strict=True)
        if self.ms_nm is not None and self.ms_nm < self.mf_nm:
            self._bad("ms_nm", self.ms_nm, f"must be >= mf_nm (={self.mf_nm})")
        for name, lo, hi in _INTEGERS:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                self._bad(name, value, "must be an integer")
            if not lo <= value <= hi:
                self._bad(name, value, f"must be in {lo}..{hi}")
        if not isinstance(self.quantise_encoder, bool):
            self._bad("quantise_encoder", self.quantise_encoder, "must be true or false")
        if self.kaff_input not in KAFF_INPUTS:
            self._bad("kaff_input", self.kaff_input, f"must be one of {KAFF_INPUTS}")
        if self.kb_input not in KB_INPUTS:
            self._bad("kb_input", self.kb_input, f"must be one of {KB_INPUTS}")
        if self.current_loop_tau_s < 0.01 / self.fs_hz:
            self._bad(
                "current_loop_tau_s",
                self.current_loop_tau_s,
                f"must be >= 1 % of the cycle (1/fs_hz = {1.0 / self.fs_hz} s)",
            )

    def _bad(self, key: str, value: object, why: str) -> None:
        raise ValueError(f"{self.source}: [sim] {key} (={value!r}) {why}")

    # derived values, SI <-> drive units
    @property
    def cycle_s(self) -> float:
        """Control cycle T = 1/Fs [s]."""
        return 1.0 / self.fs_hz

    @property
    def counts_per_rad(self) -> float:
        """Encoder counts per radian."""
        return self.position_counts_per_rev / (2.0 * math.pi)

    @property
    def mf_negative_nm(self) -> float:
        """Coulomb friction in the negative direction [N·m] (``mf_neg_nm`` or ``mf_nm``)."""
        return self.mf_nm if self.mf_neg_nm is None else self.mf_neg_nm

    @property
    def static_excess_nm(self) -> float:
        """Breakaway minus Coulomb friction [N·m], added in both directions (>= 0)."""
        return 0.0 if self.ms_nm is None else self.ms_nm - self.mf_nm


_POSITIVE = (
    "j_kgm2",
    "kt_nm_per_a",
    "current_loop_tau_s",
    "current_limit_a",
    "current_counts_per_a",
    "fs_hz",
)
_NON_NEGATIVE = (
    "b_nms_per_rad",
    "mf_nm",
    "current_noise_a",
    "kp",
    "ki_per_s",
    "kd_s",
    "following_error_counts",
)
_INTEGERS = (
    ("position_counts_per_rev", 1, 2**31 - 1),
    ("program_lsb_per_count", 1, 2**16),
    ("program_max_samples", 1, 10_000_000),
    ("recorder_max_samples", 1, 10_000_000),
    ("seed", 0, 2**63 - 1),
    ("vendor_id", 0, _U32_MAX),
    ("product_code", 0, _U32_MAX),
    ("revision", 0, _U32_MAX),
    ("serial", 0, _U32_MAX),
    ("node_id", 1, 127),
)
_FLOAT_KEYS = (
    {f.name for f in dataclasses.fields(SimConfig)}
    - {name for name, _, _ in _INTEGERS}
    - {"quantise_encoder", "kaff_input", "kb_input", "source"}
)
#: keys accepted in [sim] (node_id comes from [drive], source is not a key)
SIM_KEYS = frozenset(f.name for f in dataclasses.fields(SimConfig)) - {"node_id", "source"}


def _check_number(cfg: SimConfig, name: str, *, minimum: float | None, strict: bool) -> None:
    value = getattr(cfg, name)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        cfg._bad(name, value, "must be a finite number")
    if minimum is not None and (value <= minimum if strict else value < minimum):
        cfg._bad(name, value, f"must be {'>' if strict else '>='} {minimum}")


def sim_config_from_dict(d: Mapping[str, Any], path: str | Path = "<dict>") -> SimConfig:
    """Build a :class:`SimConfig` from a parsed profile (the mapping :func:`tomllib.load` gives).

    ``d["sim"]`` is the ``[sim]`` table (required); ``d["drive"]["identity"]`` and
    ``d["drive"]["node_id"]`` are used for defaults when present. ``path`` only names the source
    in error messages. Raises :class:`ValueError` for a missing ``[sim]``, unknown keys and bad
    values.
    """
    source = str(path)
    sim = d.get("sim")
    if not isinstance(sim, Mapping):
        raise ValueError(f"{source}: no [sim] table (the simulated drive needs one)")
    unknown = sorted(set(sim) - SIM_KEYS)
    if unknown:
        key = unknown[0]
        raise ValueError(
            f"{source}: [sim] {key} (={sim[key]!r}) is not a known key; known: {sorted(SIM_KEYS)}"
        )
    values: dict[str, Any] = {}
    drive = d.get("drive", {})
    if isinstance(drive, Mapping):
        identity = drive.get("identity", {})
        if isinstance(identity, Mapping):
            for key in ("vendor_id", "product_code", "revision", "serial"):
                if key in identity:
                    values[key] = identity[key]
        if "node_id" in drive:
            values["node_id"] = drive["node_id"]
    for key, value in sim.items():
        if key in _FLOAT_KEYS and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        values[key] = value
    return SimConfig(**values, source=source)


def load_sim_config(path: str | Path) -> SimConfig:
    """Read the ``[sim]`` table of the profile TOML file at ``path``.

    Raises :class:`ValueError` (naming the file) for TOML syntax errors, a missing ``[sim]``,
    unknown keys and bad values; :class:`OSError` if the file cannot be read.
    """
    path = Path(path)
    with path.open("rb") as f:
        try:
            doc = tomllib.load(f)
        except tomllib.TOMLDecodeError as err:
            raise ValueError(f"{path}: not valid TOML: {err}") from err
    return sim_config_from_dict(doc, path)
