"""Hypothesis mutations of the shipped profiles: wrong types, missing and unknown keys, negative,
zero, huge, tiny and NaN numbers, node id 0 or 128, overlapping or absurd object indices, a
program beyond the limits, mangled TOML text. Every mutation must end in a ProfileError naming
the file and the key, or in a valid profile whose programs plan (or are refused as a
SafetyLimitError) without a traceback, before anything talks to a drive."""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from canfftune.config.profile import load_profile, profile_from_dict
from canfftune.errors import CanfftuneError, ProfileError
from canfftune.workflow.checks import plan_programs

from .summary import record

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = {
    name: tomllib.loads((ROOT / "profiles" / f"{name}.toml").read_text())
    for name in ("paper-axis", "paper-axis-noisy", "vertical-axis")
}
FILE = "fuzz.toml"

BAD_VALUES: list[Any] = [
    "fast",
    "",
    True,
    False,
    [],
    [1, 2],
    {},
    {"x": 1},
    -1,
    0,
    -0.0,
    0.5,
    -1e-300,
    1e-300,
    1e308,
    -1e308,
    math.nan,
    math.inf,
    -math.inf,
    2**63,
    2**1100,
    -(2**70),
    128,
    255,
    256,
    0x10000,
    0xFFFF,
    0x0FFF,
    "0x2001",
    1e9,
]


def _paths(doc: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every key path in a parsed TOML document (tables, array entries and leaves)."""
    out = []
    if isinstance(doc, dict):
        for k, v in doc.items():
            if prefix[:1] == ("sim",):
                continue  # the simulated drive's table: not the tool's to validate
            out.append((*prefix, k))
            out += _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out.append((*prefix, i))
            out += _paths(v, (*prefix, i))
    return out


PATHS = {name: _paths(doc) for name, doc in SHIPPED.items()}


def _parent(doc: Any, path: tuple[Any, ...]) -> Any:
    for k in path[:-1]:
        doc = doc[k]
    return doc


def _mutate_object(draw: st.DrawFn, doc: dict[str, Any], path: tuple[Any, ...], kind: str) -> bool:
    """Overlap an object with another, or give it an absurd index."""
    objs = doc["objects"]
    if not isinstance(objs, dict) or not isinstance(objs.get(path[1]), dict):
        return False
    if kind == "overlap":
        other = draw(st.sampled_from(sorted(objs)))
        if isinstance(objs[other], dict):
            objs[path[1]] = dict(objs[other])
    else:
        objs[path[1]]["index"] = draw(
            st.sampled_from([0, -1, 0x0FFF, 0x10000, 2**40, 0x1018, 0x6041])
        )
    return True


def _mutate(draw: st.DrawFn, doc: dict[str, Any], path: tuple[Any, ...], kind: str) -> bool:
    """Apply one mutation at ``path``; False if it does not apply there."""
    parent, key = _parent(doc, path), path[-1]
    if kind == "delete":
        del parent[key]
    elif kind == "unknown" and isinstance(parent, dict):
        parent[f"{key}_typo"] = parent[key]
    elif kind == "value":
        parent[key] = draw(
            st.sampled_from(BAD_VALUES) | st.floats() | st.integers() | st.text(max_size=5)
        )
    elif (
        kind == "scale"
        and isinstance(parent[key], int | float)
        and not isinstance(parent[key], bool)
    ):
        parent[key] = parent[key] * draw(st.sampled_from([1e3, 1e-6, -1.0, 0.0, 1e300]))
    elif kind in ("overlap", "index") and path[0] == "objects" and len(path) >= 2:
        return _mutate_object(draw, doc, path, kind)
    else:
        return False
    return True


@st.composite
def mutation(draw: st.DrawFn) -> tuple[str, dict[str, Any], list[str]]:
    """A shipped profile with 1-3 mutations, and what was done (for the failure message)."""
    name = draw(st.sampled_from(sorted(SHIPPED)))
    doc = copy.deepcopy(SHIPPED[name])
    done = []
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(PATHS[name]))
        try:
            _parent(doc, path)[path[-1]]  # still there after an earlier mutation?
        except (KeyError, IndexError, TypeError):
            continue
        kind = draw(st.sampled_from(["delete", "unknown", "value", "scale", "overlap", "index"]))
        if _mutate(draw, doc, path, kind):
            done.append(f"{kind} {'.'.join(map(str, path))}")
    return name, doc, done


@settings(max_examples=400, suppress_health_check=[HealthCheck.too_slow])
@given(mutation())
def test_mutated_profile_is_refused_by_key_or_valid(case):
    name, doc, done = case
    kind = "profiles (structured mutations)"
    try:
        profile = profile_from_dict(doc, FILE)
    except ProfileError as err:
        msg = str(err)
        assert err.path == FILE and msg.startswith(f"{FILE}: "), (done, msg)
        assert err.key, (done, msg)  # the key is named
        assert "\n" not in msg and len(msg) < 600, (done, msg)
        record(kind, False)
        return
    # accepted: it must be usable as far as anything goes before the drive is touched
    assert 1 <= profile.drive.node_id <= 127, done
    for v in (
        profile.scaling.fs_hz,
        profile.scaling.kt_nm_per_a,
        profile.limits.travel_rad,
        profile.limits.current_a,
        profile.limits.velocity_rad_s,
    ):
        assert math.isfinite(v) and v > 0, (done, v)
    seen = {(o.index, o.subindex) for o in profile.objects.values()}
    assert len(seen) == len(profile.objects), done
    try:
        plan_programs(profile, 0.5)
    except CanfftuneError as err:
        assert "\n" not in str(err), (done, str(err))
        record(kind, False)
        return
    record(kind, True)


_LINES = {name: (ROOT / "profiles" / f"{name}.toml").read_text().splitlines() for name in SHIPPED}


@st.composite
def mangled_text(draw: st.DrawFn) -> str:
    lines = list(_LINES[draw(st.sampled_from(sorted(_LINES)))])
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(lines) - 1))
        kind = draw(st.sampled_from(["drop", "dup", "cut", "char"]))
        if kind == "drop":
            del lines[i]
        elif kind == "dup":
            lines.insert(i, lines[i])
        elif kind == "cut":
            lines[i] = lines[i][: draw(st.integers(0, max(0, len(lines[i]) - 1)))]
        else:
            pos = draw(st.integers(0, len(lines[i])))
            ch = draw(st.sampled_from(list("=[]\"'#.,{}x0-\t\\")))
            lines[i] = lines[i][:pos] + ch + lines[i][pos:]
    return "\n".join(lines) + "\n"


@settings(
    max_examples=200,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(mangled_text())
def test_mangled_profile_text_is_refused_or_valid(tmp_path, text):
    kind = "profiles (mangled TOML text)"
    f = tmp_path / "mangled.toml"
    f.write_text(text)
    try:
        profile = load_profile(f)
    except ProfileError as err:
        assert str(err).startswith(f"{f}: ") and "\n" not in str(err).strip(), str(err)
        record(kind, False)
        return
    try:
        plan_programs(profile, 0.5)
    except CanfftuneError:
        record(kind, False)
        return
    record(kind, True)


def test_node_id_0_and_128_name_the_key():
    for bad in (0, 128):
        doc = copy.deepcopy(SHIPPED["paper-axis"])
        doc["drive"]["node_id"] = bad
        with pytest.raises(ProfileError) as exc:
            profile_from_dict(doc, FILE)
        assert exc.value.key == "drive.node_id" and f"= {bad}" in str(exc.value)


def test_program_beyond_the_limits_is_refused_before_motion():
    doc = copy.deepcopy(SHIPPED["paper-axis"])
    doc["program"]["segment"][2]["velocity_rad_s"] = 400.0  # limit 250
    with pytest.raises(CanfftuneError, match="exceeds the profile's limits"):
        plan_programs(profile_from_dict(doc, FILE), 0.5)


def test_a_program_too_long_for_the_recorder_is_refused_without_building_it():
    # 1e-6 rad/s would take ~1e13 samples: refused from the planned durations
    doc = copy.deepcopy(SHIPPED["paper-axis"])
    doc["program"]["segment"][0]["velocity_rad_s"] = 1e-6
    with pytest.raises(CanfftuneError, match="recorder holds"):
        plan_programs(profile_from_dict(doc, FILE), 0.5)


def test_huge_integer_is_a_profile_error():
    doc = copy.deepcopy(SHIPPED["paper-axis"])
    doc["limits"]["travel_rad"] = 2**1100
    with pytest.raises(ProfileError) as exc:
        profile_from_dict(doc, FILE)
    assert exc.value.key == "limits.travel_rad"


def test_binary_file_is_a_profile_error(tmp_path):
    f = tmp_path / "binary.toml"
    f.write_bytes(b"\xd0\xcf\x11\xe0\xa1\xb1\x1a\xe1\x00")
    with pytest.raises(ProfileError):
        load_profile(f)


def test_distance_overflowing_to_inf_names_the_key():
    doc = copy.deepcopy(SHIPPED["paper-axis"])
    doc["program"]["segment"][0]["distance_rev"] = 1e308
    with pytest.raises(ProfileError) as exc:
        profile_from_dict(doc, FILE)
    assert exc.value.key == "program.segment[0].distance_rev"


def test_distance_overflowing_to_inf_is_still_refused_before_motion():
    # a Profile built in code (not loaded) with an infinite move: the planner refuses it too
    import dataclasses

    prof = profile_from_dict(copy.deepcopy(SHIPPED["paper-axis"]), FILE)
    seg = dataclasses.replace(prof.program.segments[0], distance_rad=float("inf"))
    program = dataclasses.replace(prof.program, segments=(seg, *prof.program.segments[1:]))
    with pytest.raises(ProfileError, match="program: cannot be planned"):
        plan_programs(dataclasses.replace(prof, program=program), 0.5)
