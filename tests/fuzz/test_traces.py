"""Bad traces: empty, one row, NaN/inf, constant velocity only, no reversal, wrong column names,
mixed units, huge files, and hypothesis-generated CSV files and signal mutations. Every one ends
in a TraceError / IdentificationError with a message, or in a plausible identification."""

from __future__ import annotations

import io
import math
import struct
import tracemalloc
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from canfftune.config.profile import load_profile
from canfftune.drive.units import DriveUnits
from canfftune.errors import CanfftuneError, IdentificationError, TraceError
from canfftune.identify.fit import MIN_R2, FitSettings
from canfftune.traces.trace import COLUMNS, MAX_ROWS, make_trace, read_trace, write_trace
from canfftune.workflow.analysis import fit_settings, identify_trace
from tests.helpers import FS, PAPER, model_current, paper_program

from .summary import record

PROFILE = load_profile("profiles/paper-axis.toml")
UNITS = DriveUnits.from_profile(PROFILE)
TRAJ = paper_program()
CLEAN = {
    "t_s": TRAJ.t_s,
    "velocity_rad_s": TRAJ.velocity_rad_s,
    "current_a": model_current(TRAJ, **PAPER),
}
COUNTS_PER_RAD = 10000 / (2 * math.pi)


def _identify(tr, with_profile: bool = True):
    if with_profile:
        return identify_trace(
            tr, PROFILE.scaling.kt_nm_per_a, fit_settings(PROFILE), UNITS, PROFILE.limits
        )
    return identify_trace(tr, 0.5, FitSettings())


def _clean_or_plausible(tr, with_profile: bool = True, kind: str | None = None) -> str:
    """Identify ``tr``: a clean error (its message) or a plausible result ("ok")."""
    try:
        out = _identify(tr, with_profile)
    except (TraceError, IdentificationError) as err:
        assert "\n" not in str(err) and str(err), str(err)
        if kind:
            record(kind, False)
        return str(err)
    values = out.ident.values()
    assert all(math.isfinite(v) for v in values.values()), values
    assert out.ident.j_kgm2.value > 0 and out.ident.r2 >= MIN_R2
    if kind:
        record(kind, True)
    return "ok"


def test_the_clean_trace_identifies():
    assert _clean_or_plausible(make_trace(CLEAN)) == "ok"


def _csv(tmp_path, text: str, name: str = "t.csv"):
    f = tmp_path / name
    f.write_text(text)
    return f


@pytest.mark.parametrize(
    "text,match",
    [
        ("", "no header"),
        ("# kt_nm_per_a: 0.5\n", "no header"),
        ("t_s,velocity_rad_s,current_a\n", "no rows"),
        ("t_s,velocity_rad_s,current_a\n0,1,2\n", "1 rows"),
        ("time,speed,amps\n0,1,2\n", "unknown column 'amps'"),
        ("t_s,velocity_rad_s\n0,1\n", "no current column"),
        ("t_s,velocity_rad_s,current_a,current_a\n0,1,2,3\n", "appears twice"),
        ("t_s;velocity_rad_s;current_a\n0;1;2\n", "unknown column"),
        ("t_s,velocity_rad_s,current_a\n0,1,2\n0.1,1\n", "comma-separated numbers"),
        ("t_s,velocity_rad_s,current_a\n0,1,2\n1,x,3\n", "comma-separated numbers"),
    ],
)
def test_bad_csv_files(tmp_path, text, match):
    record("traces (named bad files)", False)
    with pytest.raises(CanfftuneError, match=match):
        tr = read_trace(_csv(tmp_path, text))
        _identify(tr)


def _mutated(**cols):
    return make_trace({**CLEAN, **cols})


@pytest.mark.parametrize(
    "name,cols,match",
    [
        (
            "NaN in the velocity",
            {
                "velocity_rad_s": np.where(
                    np.arange(TRAJ.t_s.size) == 900, np.nan, CLEAN["velocity_rad_s"]
                )
            },
            "NaN/inf",
        ),
        (
            "inf in the current",
            {"current_a": np.where(np.arange(TRAJ.t_s.size) == 5, np.inf, CLEAN["current_a"])},
            "NaN/inf",
        ),
        (
            "NaN in the time",
            {"t_s": np.where(np.arange(TRAJ.t_s.size) == 7, np.nan, CLEAN["t_s"])},
            "t_s",
        ),
        ("constant velocity only", {"velocity_rad_s": np.full(TRAJ.t_s.size, 50.0)}, "no reversal"),
        ("no reversal", {"velocity_rad_s": np.abs(CLEAN["velocity_rad_s"])}, "no reversal"),
        (
            "velocity in counts/s",
            {"velocity_rad_s": CLEAN["velocity_rad_s"] * COUNTS_PER_RAD},
            "implausible velocity.*counts/s",
        ),
        (
            "current in current counts",
            {"current_a": CLEAN["current_a"] * 1000},
            "implausible current",
        ),
        (
            "current of another axis",
            {"current_a": np.random.default_rng(0).normal(0, 5, TRAJ.t_s.size)},
            "R²|implausible|ill-conditioned|inertia",
        ),
        ("time in ms", {"t_s": CLEAN["t_s"] * 1000}, "Hz"),
        ("time not uniform", {"t_s": CLEAN["t_s"] ** 1.01}, "uniformly sampled"),
        ("standing still", {"velocity_rad_s": np.zeros(TRAJ.t_s.size)}, "faster than"),
    ],
)
def test_bad_signals(name, cols, match):
    record("traces (named bad signals)", False)
    with pytest.raises(CanfftuneError, match=match):
        _identify(_mutated(**cols))


def test_counts_where_rad_s_is_expected_is_refused_without_a_profile_too():
    with pytest.raises(IdentificationError, match="implausible velocity"):
        _identify(_mutated(velocity_rad_s=CLEAN["velocity_rad_s"] * COUNTS_PER_RAD), False)


def _big_csv(path, rows: int) -> None:
    block = b"0,0,0\n" * 100_000
    with path.open("wb") as f:
        f.write(b"t_s,velocity_rad_s,current_a\n")
        for _ in range(rows // 100_000):
            f.write(block)


def test_ten_million_rows_are_refused_by_size_without_loading(tmp_path):
    f = tmp_path / "huge.csv"
    _big_csv(f, 10_000_000)
    record("traces (named bad files)", False)
    tracemalloc.start()
    try:
        with pytest.raises(TraceError, match=f"more than .* lines.*at most {MAX_ROWS} rows"):
            read_trace(f)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8 * 2**20, peak  # counted in 1 MB chunks, never parsed


def test_npz_with_a_huge_column_is_refused_from_its_header(tmp_path):
    f = tmp_path / "huge.npz"
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": "<f8", "fortran_order": False, "shape": (10_000_000,)}
    )
    with zipfile.ZipFile(f, "w") as z:
        for name in ("t_s", "velocity_rad_s", "current_a"):
            z.writestr(
                f"{name}.npy", b"\x93NUMPY" + struct.pack("<BB", 1, 0) + header.getvalue()[8:]
            )
    with pytest.raises(TraceError, match="shape \\(10000000,\\)"):
        read_trace(f)


def test_npz_that_is_not_a_zip(tmp_path):
    f = tmp_path / "x.npz"
    f.write_bytes(b"not a zip")
    with pytest.raises(TraceError, match="not a trace file"):
        read_trace(f)


# --- hypothesis: CSV files ------------------------------------------------------------------
CELLS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**6), 10**6).map(str),
    st.sampled_from(["", "nan", "inf", "-inf", "1e999", "x", " ", "1,2", "0x10"]),
)


@st.composite
def csv_text(draw: st.DrawFn) -> str:
    columns = draw(
        st.one_of(
            st.just(["t_s", "velocity_rad_s", "current_a"]),
            st.lists(st.sampled_from([*COLUMNS, "speed", "t", ""]), min_size=0, max_size=7),
        )
    )
    meta = draw(
        st.lists(
            st.sampled_from(
                ["# kt_nm_per_a: 0.5", "# fs_hz: 2500", "#", "# kt_nm_per_a: x", "# :", ""]
            ),
            max_size=3,
        )
    )
    n = draw(st.integers(0, 40))
    if draw(st.booleans()):  # rows that parse: uniform time, random signals
        rows = [",".join([f"{k / FS!r}"] + [draw(CELLS) for _ in columns[1:]]) for k in range(n)]
    else:
        rows = [",".join(draw(CELLS) for _ in columns) for _ in range(n)]
    return "\n".join([*meta, ",".join(columns), *rows]) + "\n"


@settings(
    max_examples=300,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(csv_text())
def test_generated_csv_files(tmp_path, text):
    f = tmp_path / "g.csv"
    f.write_text(text)
    try:
        tr = read_trace(f)
    except TraceError as err:
        assert str(err).startswith(f"{f}: ") and "\n" not in str(err)
        record("traces (generated CSV files)", False)
        return
    _clean_or_plausible(tr, kind="traces (generated CSV files)")


# --- hypothesis: mutations of a good recording ----------------------------------------------
@st.composite
def mutated_signals(draw: st.DrawFn) -> dict[str, np.ndarray]:
    cols = {k: v.copy() for k, v in CLEAN.items()}
    n = cols["t_s"].size
    for _ in range(draw(st.integers(1, 3))):
        name = draw(st.sampled_from(sorted(cols)))
        kind = draw(
            st.sampled_from(
                [
                    "scale",
                    "offset",
                    "nan",
                    "spike",
                    "truncate",
                    "shift",
                    "noise",
                    "constant",
                    "flip",
                ]
            )
        )
        x = cols[name]
        if kind == "scale":
            x *= draw(
                st.sampled_from(
                    [-1.0, 0.0, 1e-6, 1e-3, 2.0, 60 / (2 * math.pi), COUNTS_PER_RAD, 1e3, 1e9]
                )
            )
        elif kind == "offset":
            x += draw(st.sampled_from([-1e6, -1.0, 1.0, 1e3, 1e12]))
        elif kind == "nan":
            x[draw(st.integers(0, n - 1))] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
        elif kind == "spike":
            x[draw(st.integers(0, n - 1))] = draw(st.sampled_from([1e6, -1e30, 1e300]))
        elif kind == "truncate":
            keep = draw(st.integers(1, n))
            cols = {k: v[:keep] for k, v in cols.items()}
            n = keep
        elif kind == "shift":
            cols[name] = np.roll(x, draw(st.integers(-500, 500)))
        elif kind == "noise":
            rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
            x += rng.normal(0, draw(st.sampled_from([0.01, 1.0, 100.0])), n)
        elif kind == "constant":
            x[:] = draw(st.sampled_from([0.0, 1.0, -3.0]))
        else:
            cols[name] = x[::-1].copy()
    return cols


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@given(mutated_signals(), st.booleans())
def test_mutated_signals(cols, with_profile):
    _clean_or_plausible(make_trace(cols), with_profile, kind="traces (mutated recordings)")


def test_write_then_read_keeps_every_row(tmp_path):
    tr = make_trace(CLEAN)
    back = read_trace(write_trace(tmp_path / "t.csv", tr))
    assert len(back) == len(tr)
