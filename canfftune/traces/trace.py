"""Trace files: what a drive recorded, in SI units, as CSV (with ``#`` metadata lines) or .npz.

Columns (every column describes the instant ``t_s``, uniformly sampled):

=====================  ======  =========================================================
column                 unit    meaning
=====================  ======  =========================================================
t_s                    s       sample time (uniform, 1/Fs apart)
velocity_rad_s         rad/s   actual velocity (required)
current_a              A       measured current (torque-producing, Iq)
current_cmd_a          A       current command (to identify, at least one of the two
                               currents; a validation trace has neither)
position_rad           rad     actual position (optional)
position_demand_rad    rad     position demand (optional)
valid                  1       1: captured as it happened, 0: lost, late or made up by the
                               capture (optional; such rows may hold NaN, the fit leaves them
                               out)
=====================  ======  =========================================================

A CSV starts with optional ``# key: value`` metadata lines (``kt_nm_per_a``, ``fs_hz``, ``drive``,
``profile``, ``loop_hz``: the drive's control rate, ``velocity``: how the velocity column was
made, one of :data:`VELOCITY_CONVENTIONS`...), then one header row, then one row per sample.
Writes are atomic (temporary file and rename), so a crash never leaves half a trace.
"""

from __future__ import annotations

import io
import json
import math
import zipfile
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from ..errors import TraceError
from .files import atomic_write

FloatArray = NDArray[np.float64]

REQUIRED = ("t_s", "velocity_rad_s")
CURRENTS = ("current_a", "current_cmd_a")
OPTIONAL = ("current_a", "current_cmd_a", "position_rad", "position_demand_rad", "valid")
#: the ``velocity`` metadata: the column is the backward difference of the position over the
#: last sample (half a sample late), the central difference (zero phase), or the velocity at
#: the instant ``t_s``
VELOCITY_CONVENTIONS = ("backward", "central", "instant")
COLUMNS = REQUIRED + OPTIONAL
#: largest trace accepted (rows): ten times what the drive's recorder holds, two minutes at
#: 16 kHz; identification needs a few hundred bytes per row, so this bounds memory to ~1 GB
MAX_ROWS = 2_000_000
#: largest trace file accepted [bytes] (2 million rows of six full-precision columns are ~300 MB)
MAX_BYTES = 512 * 1024 * 1024


@dataclass(frozen=True)
class Trace:
    """A recording in SI units; ``columns`` maps column name -> 1-D float array."""

    columns: Mapping[str, FloatArray]
    metadata: Mapping[str, str] = field(default_factory=dict)

    @property
    def t_s(self) -> FloatArray:
        """Sample times [s]."""
        return self.columns["t_s"]

    @property
    def velocity_rad_s(self) -> FloatArray:
        """Actual velocity [rad/s]."""
        return self.columns["velocity_rad_s"]

    def get(self, name: str) -> FloatArray | None:
        """A column by name (SI units), None if the trace has none."""
        return self.columns.get(name)

    def __len__(self) -> int:
        return int(self.t_s.size)

    @property
    def fs_hz(self) -> float:
        """Sampling rate from the time column; raises TraceError if it is not uniform."""
        t = self.t_s
        if t.size < 2:
            raise TraceError(f"the trace has {t.size} rows; a trace needs many samples")
        bad = ~np.isfinite(t)
        if bad.any():
            raise TraceError(
                f"t_s has {int(bad.sum())} NaN/inf values (first at row "
                f"{int(np.argmax(bad)) + 1}); repair or re-record the trace"
            )
        dt = np.diff(t)
        step = (t[-1] - t[0]) / (t.size - 1)
        if not (math.isfinite(step) and step > 0):
            raise TraceError(f"t_s does not increase (step {step!r} s); check the time column")
        if np.max(np.abs(dt - step)) > 1e-3 * step:
            k = int(np.argmax(np.abs(dt - step)))
            raise TraceError(
                f"t_s is not uniformly sampled (step {dt[k]:.6g} s at row {k + 1}, "
                f"mean {step:.6g} s); resample or re-record"
            )
        return 1.0 / step


def _check_columns(columns: Collection[str], source: str) -> None:
    unknown = sorted(set(columns) - set(COLUMNS))
    if unknown:
        raise TraceError(
            f"{source}: unknown column {unknown[0]!r}; expected columns {', '.join(COLUMNS)}"
        )
    missing = [c for c in REQUIRED if c not in columns]
    if missing:
        raise TraceError(
            f"{source}: missing column {missing[0]!r} (have "
            f"{', '.join(columns) or 'none'}); a trace needs {', '.join(REQUIRED)} "
            "and current_a or current_cmd_a"
        )


def require_current(trace: Trace, source: str = "the trace") -> None:
    """Refuse to identify a trace without a current column (a validation trace holds only
    positions): TraceError naming ``source``."""
    if not any(c in trace.columns for c in CURRENTS):
        raise TraceError(
            f"{source}: no current column; identifying needs current_a (measured) or "
            "current_cmd_a (a validation trace holds only the positions: identify the run's "
            "trace.csv)"
        )


def make_trace(
    columns: Mapping[str, FloatArray],
    metadata: Mapping[str, str] | None = None,
    source: str = "trace",
) -> Trace:
    """Check names and lengths and build a Trace."""
    _check_columns(columns, source)
    try:
        cols = {k: np.asarray(v, dtype=np.float64).reshape(-1) for k, v in columns.items()}
    except (ValueError, TypeError) as err:
        raise TraceError(f"{source}: a column is not numbers ({err})") from err
    n = cols["t_s"].size
    for k, v in cols.items():
        if v.size != n:
            raise TraceError(f"{source}: column {k!r} has {v.size} rows, t_s has {n}")
    if n == 0:
        raise TraceError(f"{source}: the trace has no rows")
    if "valid" in cols and not np.all((cols["valid"] == 0.0) | (cols["valid"] == 1.0)):
        raise TraceError(f"{source}: column 'valid' must hold 0 or 1 in every row")
    meta = dict(metadata or {})
    conv = meta.get("velocity")
    if conv is not None and conv not in VELOCITY_CONVENTIONS:
        raise TraceError(
            f"{source}: metadata velocity = {conv!r}; expected one of "
            f"{', '.join(VELOCITY_CONVENTIONS)}"
        )
    return Trace(cols, meta)


def _header(f: IO[str], source: str) -> tuple[dict[str, str], list[str], int]:
    """The ``# key: value`` metadata lines and the header row, checked; and the header's line
    number in the file (1 is the first)."""
    meta: dict[str, str] = {}
    for number, line in enumerate(f, start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            key, sep, value = s[1:].partition(":")
            if sep:
                meta[key.strip()] = value.strip()
            continue
        header = [h.strip() for h in s.split(",")]
        if len(set(header)) != len(header):
            raise TraceError(f"{source}: a column name appears twice in the header {header}")
        _check_columns(header, source)  # before any row is parsed
        return meta, header, number
    raise TraceError(
        f"{source}: no header row; the first non-comment line must name the "
        f"columns ({', '.join(COLUMNS)})"
    )


def _bad_row(rows: list[str], numbers: list[int], width: int, source: str) -> TraceError:
    """The error for the first row that is not ``width`` comma-separated numbers, by its line
    number in the file."""
    for row, number in zip(rows, numbers, strict=True):
        cells = row.split(",")
        try:
            ok = len(cells) == width and all(isinstance(float(c), float) for c in cells)
        except ValueError:
            ok = False
        if not ok:
            short = number == numbers[-1] and len(cells) < width
            cut = " (the file may be cut short)" if short else ""
            return TraceError(
                f"{source}: line {number}: {_quote(row)} is not {width} comma-separated "
                f"numbers{cut}"
            )
    return TraceError(f"{source}: a row is not {width} comma-separated numbers")


def _quote(row: str, limit: int = 40) -> str:
    return repr(row if len(row) <= limit else row[: limit - 3] + "...")


def _check_finite(cols: Mapping[str, FloatArray], source: str, where: Any) -> None:
    """Refuse a NaN or inf in a sample the trace does not mark invalid, naming the column and
    ``where(sample)`` (a CSV's line, an .npz's sample)."""
    valid = cols.get("valid")
    for name, col in cols.items():
        bad = ~np.isfinite(col)
        if valid is not None and valid.size == col.size:
            bad &= valid != 0.0
        if bad.any():
            k, more = int(np.argmax(bad)), int(bad.sum()) - 1
            also = f" (and {more} more in the column)" if more else ""
            raise TraceError(
                f"{source}: {where(k)}: {name} = {float(col[k])!r}{also}; repair the trace, or "
                "mark such samples valid = 0"
            )


def _parse_csv(f: IO[str], source: str) -> Trace:
    meta, header, at = _header(f, source)
    rows: list[str] = []
    numbers: list[int] = []  # each row's line number in the file
    for number, line in enumerate(f, start=at + 1):
        s = line.strip()
        if s and not s.startswith("#"):
            rows.append(s)
            numbers.append(number)
            if len(rows) > MAX_ROWS:
                raise TraceError(
                    f"{source}: more than {MAX_ROWS} rows; split the recording or record at a "
                    "lower rate"
                )
    if not rows:
        data = np.zeros((0, len(header)))
    else:
        try:
            data = np.loadtxt(rows, delimiter=",", dtype=np.float64, ndmin=2)
        except ValueError as err:
            raise _bad_row(rows, numbers, len(header), source) from err
    if data.shape[1] != len(header):
        raise _bad_row(rows, numbers, len(header), source)
    cols = {h: data[:, i] for i, h in enumerate(header)}
    _check_finite(cols, source, lambda k: f"line {numbers[k]}")
    return make_trace(cols, meta, source)


def _too_big(source: str, what: str) -> TraceError:
    return TraceError(
        f"{source}: {what}; a trace may have at most {MAX_ROWS} rows "
        f"({MAX_BYTES // 2**20} MB): split the recording or record at a lower rate"
    )


def _check_size(p: Path, source: str) -> None:
    """Refuse a file too big to identify before reading it: by its size, then (CSV) by
    counting lines in 1 MB chunks, stopping as soon as the count is over the limit."""
    size = p.stat().st_size
    if size > MAX_BYTES:
        raise _too_big(source, f"the file has {size / 2**20:.0f} MB")
    if p.suffix == ".npz":
        return
    lines = 0
    with p.open("rb") as f:
        while chunk := f.read(1 << 20):
            lines += chunk.count(b"\n")
            if lines > MAX_ROWS + 1000:  # slack for the header and comment lines
                raise _too_big(source, f"the file has more than {lines} lines")


def _check_npz(z: zipfile.ZipFile, source: str) -> None:
    """Refuse an .npz whose arrays are too big, from their headers (nothing is loaded)."""
    for info in z.infolist():
        if info.file_size > MAX_BYTES:
            raise _too_big(source, f"{info.filename} unpacks to {info.file_size / 2**20:.0f} MB")
        if not info.filename.endswith(".npy"):
            continue
        with z.open(info) as f:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, _, _ = np.lib.format.read_array_header_1_0(f)
            else:
                shape, _, _ = np.lib.format.read_array_header_2_0(f)
        if int(np.prod(shape)) > MAX_ROWS:
            raise _too_big(source, f"column {info.filename[:-4]!r} has shape {shape}")


def read_trace(path: str | Path) -> Trace:
    """Read a CSV or .npz trace; raises TraceError naming the file and what is wrong. Files
    over :data:`MAX_ROWS` rows or :data:`MAX_BYTES` are refused before they are parsed."""
    p = Path(path)
    src = str(p)
    try:
        _check_size(p, src)
        if p.suffix == ".npz":
            with zipfile.ZipFile(p) as zf:
                _check_npz(zf, src)
            with np.load(p, allow_pickle=False) as z:
                cols = {k: z[k] for k in z.files if k != "metadata"}
                meta = json.loads(str(z["metadata"])) if "metadata" in z.files else {}
            if not isinstance(meta, dict):
                raise TraceError(f"{src}: the metadata is not a JSON object")
            tr = make_trace(cols, {str(k): str(v) for k, v in meta.items()}, src)
            _check_finite(tr.columns, src, lambda k: f"sample {k} (t_s row {k + 1})")
            return tr
        with p.open("r", encoding="utf-8") as f:
            return _parse_csv(f, src)
    except OSError as err:
        raise TraceError(f"{src}: cannot read the trace ({err.strerror or err})") from err
    except (
        ValueError,
        UnicodeDecodeError,
        zipfile.BadZipFile,
        EOFError,
        KeyError,
        TypeError,
    ) as err:
        if isinstance(err, TraceError):
            raise
        raise TraceError(f"{src}: not a trace file ({type(err).__name__}: {err})") from err


def write_trace(path: str | Path, trace: Trace) -> Path:
    """Write ``trace`` as CSV (``.csv``) or .npz, atomically. Returns the path."""
    p = Path(path)
    names = [c for c in COLUMNS if c in trace.columns]
    if p.suffix == ".npz":

        def write_npz(f: IO[bytes]) -> None:
            arrays: dict[str, Any] = {k: trace.columns[k] for k in names}
            arrays["metadata"] = np.array(json.dumps(dict(trace.metadata)))
            np.savez_compressed(f, **arrays)

        return atomic_write(p, write_npz)

    def write_csv(f: IO[bytes]) -> None:
        text = io.StringIO()
        for k, v in trace.metadata.items():
            text.write(f"# {k}: {v}\n")
        text.write(",".join(names) + "\n")
        f.write(text.getvalue().encode())
        np.savetxt(
            f, np.column_stack([trace.columns[k] for k in names]), delimiter=",", fmt="%.17g"
        )

    return atomic_write(p, write_csv)
