"""The [csp] table: defaults, and every bad value refused naming file, key and value."""

from __future__ import annotations

import pytest

from canfftune.bus.budget import cycle_budget
from canfftune.config.csp import PdoSpec, csp_config
from canfftune.config.objects import STANDARD_OBJECTS
from canfftune.config.profile import load_profile, profile_from_dict
from canfftune.errors import ProfileError
from tests.csp.harness import CSP_PROFILE, OFFSETS_PROFILE, document


def _config(path=CSP_PROFILE, objects=None, **csp):
    doc = document(path, **csp)
    doc.setdefault("objects", {})
    for name, ref in (objects or {}).items():
        if ref is None:
            doc["objects"][name] = {"index": 0x5FFF, "subindex": 0, "type": "uint8"}
            doc["objects"].pop(name)
        else:
            doc["objects"][name] = ref
    return csp_config(profile_from_dict(doc, "axis.toml"))


def test_shipped_profiles():
    cfg = csp_config(load_profile(CSP_PROFILE))
    assert (cfg.cycle_hz, cfg.pacing, cfg.feedforward, cfg.current_source) == (
        500.0,
        "wall_clock",
        "drive_gains",
        "torque_actual",
    )
    assert cfg.rpdos == (PdoSpec(1, None, ("target_position",)),)
    assert cfg.tpdos == (
        PdoSpec(1, None, ("position_actual", "following_error_actual")),
        PdoSpec(2, None, ("statusword", "torque_actual")),
    )
    assert cfg.velocity_source == "position" and cfg.period_object == "auto"
    assert cfg.tpdos[0].can_id("tpdo", 5) == 0x185 and cfg.tpdos[1].can_id("tpdo", 5) == 0x285
    off = csp_config(load_profile(OFFSETS_PROFILE))
    assert (off.cycle_hz, off.feedforward, off.offset_lead_s) == (500.0, "torque_offset", None)
    assert off.rpdos[0].objects == ("target_position", "torque_offset")
    std = load_profile("profiles/cia402-csp.toml")
    assert csp_config(std).bitrate_bit_s == 1_000_000
    # a standard drive's profile needs no [objects]: CiA 402's own
    assert std.objects == STANDARD_OBJECTS
    assert cycle_budget(csp_config(std).frame_bytes(std), 500.0, 1_000_000).load < 0.3


def test_defaults_fill_a_minimal_table():
    doc = document()
    doc["csp"] = {}
    cfg = csp_config(profile_from_dict(doc, "axis.toml"))
    assert cfg.cycle_hz == 500.0 and cfg.pacing == "wall_clock"
    assert cfg.current_source == "torque_actual" and cfg.feedforward == "torque_offset"
    assert cfg.velocity_source == "position" and cfg.validation_attempts == 3
    assert cfg.latency_cycles is None and cfg.max_bus_load == 0.7
    assert cfg.tpdos == (
        PdoSpec(1, None, ("position_actual", "following_error_actual")),
        PdoSpec(2, None, ("statusword", "torque_actual")),
    )
    doc["csp"] = {"velocity_source": "velocity_actual", "current_source": "current_actual"}
    cfg = csp_config(profile_from_dict(doc, "axis.toml"))
    assert cfg.tpdos[1] == PdoSpec(2, None, ("statusword", "current_actual", "velocity_actual"))


def test_missing_table_is_all_defaults():
    doc = document()
    del doc["csp"]
    assert csp_config(profile_from_dict(doc, "axis.toml")).cycle_hz == 500.0


def test_the_old_lockstep_keys_are_refused():
    for key, value in (("sync_echo", {"index": 0x2030}), ("gap", "interpolate")):
        with pytest.raises(ProfileError, match=f"csp.{key}: unknown"):
            _config(**{key: value})


@pytest.mark.parametrize(
    "csp,objects,key,text",
    [
        ({"cycle_hz": 0}, None, "csp.cycle_hz", "= 0: expected > 0"),
        ({"cycle_hz": 5000.0}, None, "csp.cycle_hz", "= 5000.0: expected > 0 and <= 2500"),
        ({"cycle_hz": 125.0}, None, "csp.cycle_hz", "twice identify.cutoff_hz (88 Hz)"),
        ({"cycle_hz": 1000.0}, None, "csp.cycle_hz", "a whole number of its cycles per SYNC"),
        ({"cycle_hz": "fast"}, None, "csp.cycle_hz", "= 'fast': expected a number"),
        ({"pacing": "asap"}, None, "csp.pacing", "'asap': expected one of wall_clock, lockstep"),
        ({"tpdo_timeout_s": -1}, None, "csp.tpdo_timeout_s", "= -1"),
        ({"max_bus_load": 1.5}, None, "csp.max_bus_load", "= 1.5: expected > 0 and <= 1"),
        ({"validation_attempts": 0}, None, "csp.validation_attempts", "expected an integer 1..10"),
        ({"latency_cycles": "soon"}, None, "csp.latency_cycles", "expected an integer 0..16"),
        ({"check_scaling": "yes"}, None, "csp.check_scaling", "expected true or false"),
        ({"bitrate_bit_s": 2_000_000}, None, "csp.bitrate_bit_s", "1000..1000000"),
        ({"sync_cob_id": 0x800}, None, "csp.sync_cob_id", "= 2048: expected an integer 1..2047"),
        ({"turbo": True}, None, "csp.turbo", "unknown key (value True)"),
        ({"feedforward": "drive_gains"}, {"kaff": None}, "csp.feedforward", "needs objects.kaff"),
        (
            {"rpdo": [{"number": 1, "objects": ["target_position", "torque_offset"]}]},
            {"torque_offset": {"index": 0x60B2, "subindex": 0, "type": "int16"}},
            "csp.rpdo",
            'only with feedforward = "torque_offset"',
        ),
        (
            {"rpdo": [{"number": 1, "objects": ["position_actual"]}]},
            None,
            "csp.rpdo[0].objects",
            "'position_actual' cannot go in an RPDO",
        ),
        ({"rpdo": []}, None, "csp.rpdo", "expected [[csp.rpdo]] tables"),
        (
            {"rpdo": [{"number": 1, "objects": ["target_position"], "cob_id": 0x7FF}]},
            None,
            "csp.rpdo[0].cob_id",
            "= 2047: expected an integer 385..1407",
        ),
        (
            {"rpdo": [{"number": 5, "objects": ["target_position"]}]},
            None,
            "csp.rpdo[0].cob_id",
            "RPDO 5 has no predefined COB-ID",
        ),
        (
            {"rpdo": [{"number": 1, "objects": ["target_position"], "inhibit": 3}]},
            None,
            "csp.rpdo[0].inhibit",
            "unknown key (value 3)",
        ),
        (
            {
                "tpdo": [
                    {"number": 1, "objects": ["position_actual", "velocity_actual", "statusword"]}
                ]
            },
            None,
            "csp.tpdo[0].objects",
            "10 bytes, a PDO carries at most 8",
        ),
        (
            {
                "tpdo": [
                    {"number": 1, "objects": ["position_actual", "velocity_actual"]},
                    {"number": 1, "objects": ["statusword", "torque_actual"]},
                ]
            },
            None,
            "csp.tpdo[1].number",
            "= 1: two TPDOs with the same number",
        ),
        (
            {
                "tpdo": [
                    {"number": 1, "objects": ["position_actual", "velocity_actual"]},
                    {"number": 2, "objects": ["torque_actual"]},
                ]
            },
            None,
            "csp.tpdo",
            "no TPDO carries 'statusword'",
        ),
        (
            {
                "tpdo": [
                    {"number": 1, "objects": ["position_actual", "statusword"]},
                    {"number": 2, "objects": ["velocity_actual", "statusword", "torque_actual"]},
                ]
            },
            None,
            "csp.tpdo",
            "'statusword' is carried 2 times",
        ),
        (
            {"tpdo": [{"number": 1, "objects": ["position_actual", "kaff"]}]},
            None,
            "csp.tpdo[0].objects",
            "'kaff' cannot go in a",
        ),
        (
            {
                "tpdo": [
                    {
                        "number": 1,
                        "cob_id": 0x201,
                        "objects": ["position_actual", "velocity_actual"],
                    },
                    {"number": 2, "objects": ["statusword", "torque_actual"]},
                ],
                "rpdo": [{"number": 1, "cob_id": 0x201, "objects": ["target_position"]}],
            },
            None,
            "csp.tpdo",
            "COB-ID 0x201 is used twice (also by rpdo)",
        ),
    ],
)
def test_bad_values_name_file_key_value(csp, objects, key, text):
    with pytest.raises(ProfileError) as err:
        _config(objects=objects, **csp)
    assert err.value.path == "axis.toml" and err.value.key == key, str(err.value)
    assert text in str(err.value)
    assert str(err.value).startswith((f"axis.toml: {key}: ", f"axis.toml: {key} = "))


def test_counts_per_second_velocity_required():
    doc = document()
    doc["recorder"] = {"velocity_unit": "counts/sample"}
    with pytest.raises(ProfileError, match=r"recorder.velocity_unit = 'counts/sample'"):
        csp_config(profile_from_dict(doc, "axis.toml"))


def test_explicit_cob_ids_are_kept():
    cfg = _config(
        tpdo=[
            {"number": 1, "cob_id": 0x190, "objects": ["position_actual"]},
            {"number": 3, "objects": ["velocity_actual"]},
            {"number": 2, "objects": ["statusword", "torque_actual"]},
        ]
    )
    assert [t.can_id("tpdo", 7) for t in cfg.tpdos] == [0x190, 0x387, 0x287]
