"""The [sim] table of a profile (canfftune_sim.config)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from canfftune_sim import SimConfig, load_sim_config, sim_config_from_dict

PROFILES = Path(__file__).resolve().parents[2] / "profiles"


def test_shipped_profiles() -> None:
    paper = load_sim_config(PROFILES / "paper-axis.toml")
    assert paper.j_kgm2 == 0.001 and paper.b_nms_per_rad == 0.02
    assert paper.mf_nm == 0.5 and paper.mf_negative_nm == 0.5 and paper.static_excess_nm == 0.0
    assert paper.ma_nm == 1.0 and paper.kt_nm_per_a == 0.5
    assert paper.current_loop_tau_s == 0.0008 and paper.fs_hz == 2500.0
    assert paper.position_counts_per_rev == 10000 and paper.current_counts_per_a == 1000.0
    assert (paper.kp, paper.ki_per_s, paper.kd_s) == (0.75, 26.0, 0.433)
    assert paper.following_error_counts == 100000.0
    assert paper.program_lsb_per_count == 256 and paper.seed == 1
    assert (paper.vendor_id, paper.product_code, paper.revision) == (0xCAF, 0xFEED01, 0x10000)
    assert paper.node_id == 1 and paper.source.endswith("paper-axis.toml")
    assert not paper.quantise_encoder and paper.current_noise_a == 0.0
    noisy = load_sim_config(PROFILES / "paper-axis-noisy.toml")
    assert noisy.quantise_encoder and noisy.current_noise_a == 0.2
    assert dataclasses.replace(noisy, current_noise_a=0.0, quantise_encoder=False, source="") == (
        dataclasses.replace(paper, source="")
    )


def test_defaults_are_the_paper_axis() -> None:
    cfg = sim_config_from_dict({"sim": {}})
    assert cfg == dataclasses.replace(SimConfig(), source="<dict>")
    assert cfg.kaff_input == "counts/sample^2" and cfg.kb_input == "counts/sample"
    assert cfg.program_max_samples == 200_000 and cfg.recorder_max_samples == 200_000
    assert cfg.serial == 0


def test_identity_from_sim_overrides_drive_identity() -> None:
    doc = {
        "drive": {"node_id": 5, "identity": {"vendor_id": 1, "product_code": 2, "serial": 9}},
        "sim": {"vendor_id": 7, "stribeck_speed_rad_s": 3, "ms_nm": 0.7, "mf_neg_nm": 0.3},
    }
    cfg = sim_config_from_dict(doc)
    assert (cfg.vendor_id, cfg.product_code, cfg.serial, cfg.node_id) == (7, 2, 9, 5)
    assert cfg.stribeck_speed_rad_s == 3.0 and isinstance(cfg.stribeck_speed_rad_s, float)
    assert cfg.static_excess_nm == pytest.approx(0.2) and cfg.mf_negative_nm == 0.3


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("j_kgm2", 0.0),
        ("j_kgm2", "heavy"),
        ("b_nms_per_rad", -1.0),
        ("kt_nm_per_a", True),
        ("ms_nm", 0.1),  # below mf_nm
        ("stribeck_speed_rad_s", 0.0),
        ("current_noise_a", float("nan")),
        ("position_counts_per_rev", 10000.5),
        ("quantise_encoder", 1),
        ("kaff_input", "rad/s"),
        ("kb_input", "counts/sample^2"),
        ("seed", -1),
        ("vendor_id", 2**32),
        ("current_loop_tau_s", 1e-7),
        ("frobnicate", 1.0),
    ],
)
def test_bad_values_name_file_key_and_value(key: str, value: object, tmp_path: Path) -> None:
    with pytest.raises(ValueError) as err:
        sim_config_from_dict({"sim": {key: value}}, path="axis.toml")
    text = str(err.value)
    assert "axis.toml" in text and key in text and repr(value) in text


def test_missing_sim_table_and_bad_toml(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"no \[sim\] table"):
        sim_config_from_dict({"drive": {}})
    bad = tmp_path / "bad.toml"
    bad.write_text("[sim\nj_kgm2 = 1")
    with pytest.raises(ValueError, match="bad.toml"):
        load_sim_config(bad)
    good = tmp_path / "good.toml"
    good.write_text("[drive]\nnode_id = 3\n[sim]\nj_kgm2 = 0.002\n")
    cfg = load_sim_config(good)
    assert cfg.node_id == 3 and cfg.j_kgm2 == 0.002 and str(good) == cfg.source


def test_replace_validates() -> None:
    cfg = SimConfig()
    assert dataclasses.replace(cfg, j_kgm2=0.002).j_kgm2 == 0.002
    with pytest.raises(ValueError, match="fs_hz"):
        dataclasses.replace(cfg, fs_hz=-1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.j_kgm2 = 1.0  # type: ignore[misc]
