import copy
import math
import tomllib
from pathlib import Path

import pytest

from canfftune.config.profile import load_profile, profile_from_dict
from canfftune.errors import ProfileError

PROFILES = sorted(p for p in Path("profiles").glob("*.toml") if "machine" not in p.name)
BASE = tomllib.loads(Path("profiles/paper-axis.toml").read_text())


@pytest.mark.parametrize("path", PROFILES, ids=lambda p: p.name)
def test_shipped_profiles_load(path):
    p = load_profile(path)
    assert 1 <= p.drive.node_id <= 127
    assert 2 <= len(p.program.segments) <= 3


def test_paper_axis_values():
    p = load_profile("profiles/paper-axis.toml")
    assert p.scaling.fs_hz == 2500.0
    assert p.program.segments[0].distance_rad == pytest.approx(10 * math.pi)
    assert p.program.validation.distance_rad == pytest.approx(120 * math.pi)
    assert p.objects["kaff"].index == 0x2001 and p.objects["kaff"].subindex == 1
    assert p.drive.identity.vendor_id == 0xCAF


def _broken(mutate):
    d = copy.deepcopy(BASE)
    mutate(d)
    with pytest.raises(ProfileError) as exc:
        profile_from_dict(d, "x.toml")
    msg = str(exc.value)
    assert msg.startswith("x.toml: ") and "\n" not in msg
    return msg


def test_missing_key():
    msg = _broken(lambda d: d["scaling"].pop("kt_nm_per_a"))
    assert "scaling.kt_nm_per_a" in msg and "missing" in msg


def test_unknown_key():
    msg = _broken(lambda d: d["limits"].__setitem__("velocty_rad_s", 3.0))
    assert "limits.velocty_rad_s" in msg and "unknown" in msg


def test_wrong_type_and_range():
    assert "expected a number" in _broken(lambda d: d["scaling"].__setitem__("fs_hz", "fast"))
    assert "drive.node_id" in _broken(lambda d: d["drive"].__setitem__("node_id", 128))
    assert "= 0" in _broken(lambda d: d["drive"].__setitem__("node_id", 0))
    assert "finite" in _broken(lambda d: d["scaling"].__setitem__("kt_nm_per_a", float("nan")))
    assert "> 0" in _broken(lambda d: d["limits"].__setitem__("current_a", -1.0))
    assert "kaff_input" in _broken(lambda d: d["scaling"].__setitem__("kaff_input", "furlongs"))


def test_segments_count_and_objects():
    one = BASE["program"]["segment"][:1]
    assert "2 or 3" in _broken(lambda d: d["program"].__setitem__("segment", one))
    msg = _broken(lambda d: d["objects"].__setitem__("kb", dict(d["objects"]["kaff"])))
    assert "same object" in msg
    assert "program.segment[1].distance_rad" in _broken(
        lambda d: d["program"]["segment"][1].__setitem__("distance_rad", 3.0)
    )


def test_bad_toml_and_missing_file(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[drive\nname = 1")
    with pytest.raises(ProfileError, match="not valid TOML"):
        load_profile(f)
    with pytest.raises(ProfileError, match="cannot read"):
        load_profile(tmp_path / "nope.toml")


def test_a_linear_axis_gives_its_lead_and_a_rotary_one_none():
    assert load_profile("profiles/paper-axis.toml").scaling.lead_mm_per_rev is None
    assert load_profile("profiles/vertical-axis.toml").scaling.lead_mm_per_rev == 10.0
    msg = _broken(lambda d: d["scaling"].__setitem__("lead_mm_per_rev", 0.0))
    assert "scaling.lead_mm_per_rev" in msg and "> 0" in msg
