"""Machine files: parsed into frozen dataclasses, every mistake refused with file and key."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from canfftune.config.machine import load_machine
from canfftune.errors import ProfileError

MACHINE = Path("profiles/sim-machine.toml")
PROFILES = Path("profiles").resolve()


def _write(tmp_path, text):
    p = tmp_path / "m-machine.toml"
    p.write_text(text)
    return p


def _axis(name, profile, node_id=None, extra=""):
    node = f"node_id = {node_id}\n" if node_id is not None else ""
    return f'[[axis]]\nname = "{name}"\nprofile = "{PROFILES / profile}"\n{node}{extra}\n'


def test_shipped_machine():
    m = load_machine(MACHINE)
    assert m.name == "sim-machine" and m.on_failure == "stop"
    assert [
        (a.name, a.node_id, a.profile.drive.node_id, a.profile.drive.motion) for a in m.axes
    ] == [("x", 1, 1, "table"), ("z", 2, 2, "table"), ("y", 3, 3, "csp")]
    assert m.axes[0].profile_path == Path("profiles/paper-axis.toml")
    assert [tuple(a.name for a in b) for b in m.batches()] == [("x",), ("z",), ("y",)]
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.axes[0].node_id = 5


def test_groups_run_together_where_their_first_axis_stands(tmp_path):
    p = _write(
        tmp_path,
        _axis("a", "paper-axis.toml", 1)
        + _axis("b", "vertical-axis.toml", 2, 'independent = "g"')
        + _axis("c", "paper-axis-csp.toml", 3)
        + _axis("d", "paper-axis-noisy.toml", 4, 'independent = "g"'),
    )
    m = load_machine(p)
    assert m.name == "m-machine"  # default: the file name
    assert [tuple(a.name for a in b) for b in m.batches()] == [("a",), ("b", "d"), ("c",)]
    assert m.axes[3].profile.drive.node_id == 4  # the machine's node id wins


@pytest.mark.parametrize(
    "text,key,what",
    [
        (
            '[machine]\non_failure = "retry"\n' + _axis("a", "paper-axis.toml"),
            "machine.on_failure",
            "'retry': expected one of stop, continue",
        ),
        ("[machine]\nspeed = 1\n" + _axis("a", "paper-axis.toml"), "machine.speed", "unknown key"),
        ("[machines]\n", "machines", "unknown table"),
        ('[machine]\nname = "m"\n', "axis", "expected one or more [[axis]] tables"),
        (
            _axis("a", "paper-axis.toml", 1) + _axis("a", "vertical-axis.toml", 2),
            "axis[1].name",
            "axis[0] has the same name",
        ),
        (_axis("a/b", "paper-axis.toml", 1), "axis[0].name", "letters, digits"),
        (
            _axis("a", "paper-axis.toml", 1) + _axis("b", "vertical-axis.toml", 1),
            "axis[1].node_id",
            "= 1: axis 'a' is on the same node",
        ),
        (
            _axis("a", "paper-axis.toml", 128),
            "axis[0].node_id",
            "= 128: expected an integer 1..127",
        ),
        (_axis("a", "nope.toml"), "axis[0].profile", "no such file"),
        (_axis("a", "paper-axis.toml", 1, "speed = 2"), "axis[0].speed", "unknown key (value 2)"),
        (
            _axis("a", "paper-axis-csp.toml", 1, 'independent = "g"')
            + _axis("b", "paper-axis-csp-offsets.toml", 2, 'independent = "g"'),
            "axis[1].independent",
            "one SYNC producer",
        ),
    ],
)
def test_bad_machine_files(tmp_path, text, key, what):
    p = _write(tmp_path, text)
    with pytest.raises(ProfileError) as err:
        load_machine(p)
    assert err.value.path == str(p) and err.value.key == key, str(err.value)
    assert what in str(err.value)


def test_pdo_cob_ids_must_not_collide(tmp_path):
    text = (
        (PROFILES / "paper-axis-csp.toml")
        .read_text()
        .replace(
            'feedforward = "drive_gains"',
            'feedforward = "drive_gains"\n\n[[csp.tpdo]]\nnumber = 1\ncob_id = 0x182\n'
            'objects = ["position_actual"]\n\n[[csp.tpdo]]\nnumber = 2\n'
            'objects = ["statusword", "torque_actual"]\n#',
        )
    )
    assert "cob_id = 0x182" in text
    (tmp_path / "csp.toml").write_text(text)
    p = _write(
        tmp_path,
        _axis("x", "paper-axis-csp-offsets.toml", 2)
        + '[[axis]]\nname = "y"\nprofile = "csp.toml"\nnode_id = 3\n',
    )
    with pytest.raises(
        ProfileError,
        match=r"axis\[1\]: PDO COB-ID 0x182 of axis 'y' is also "
        r"used by a PDO of axis 'x'",
    ):
        load_machine(p)


def test_a_bad_profile_names_its_own_file(tmp_path):
    (tmp_path / "bad.toml").write_text("[drive]\nname = 1\n")
    p = _write(tmp_path, '[[axis]]\nname = "a"\nprofile = "bad.toml"\n')
    with pytest.raises(ProfileError) as err:
        load_machine(p)
    assert err.value.path == str(tmp_path / "bad.toml")
