"""`canfftune scan`: the nodes on a bus, their identity and the profiles that fit."""

from __future__ import annotations

import json
from pathlib import Path

from click.testing import CliRunner

from canfftune.machine import load_machine

from .harness import axis, cli, sims

MACHINE = Path("profiles/sim-machine.toml")


def test_scan_the_simulated_machine():
    r = CliRunner().invoke(
        cli,
        [
            "scan",
            "--sim",
            "--machine",
            str(MACHINE),
            "--profiles",
            "profiles",
            "--json",
            "--wait-s",
            "0.3",
        ],
    )
    assert r.exit_code == 0, r.output + r.stderr
    nodes = json.loads(r.stdout)["nodes"]
    assert [n["node_id"] for n in nodes] == [1, 2, 3]
    assert [n["product_code"] for n in nodes] == ["0x00FEED01", "0x00FEED02", "0x00FEED04"]
    assert all(n["vendor_id"] == "0x00000CAF" and n["device_type"] == "0x00020192" for n in nodes)
    assert nodes[0]["device_name"] == "canfftune sim feed drive"
    fits = [{p["name"] for p in n["profiles"]} for n in nodes]
    assert "paper-axis" in fits[0] and "vertical-axis" not in fits[0]
    assert fits[1] == {"vertical-axis"}
    assert fits[2] == {"paper-axis-csp-offsets"}
    assert nodes[2]["profiles"][0]["motion"] == "csp"


def test_scan_a_bus_with_an_unknown_drive(tmp_path):
    odd = (
        Path("profiles/paper-axis.toml")
        .read_text()
        .replace("product_code = 0x00FEED01", "product_code = 0x0000BEEF")
    )
    (tmp_path / "odd.toml").write_text(odd)
    m = tmp_path / "m-machine.toml"
    m.write_text(
        axis("a", "vertical-axis.toml", 9)
        + f'[[axis]]\nname = "b"\nprofile = "{tmp_path / "odd.toml"}"\nnode_id = 5\n'
    )
    with sims(load_machine(m)) as (_, bus):
        r = CliRunner().invoke(
            cli,
            [
                "scan",
                "--interface",
                "virtual",
                "--channel",
                bus.channel,
                "--profiles",
                "profiles",
                "--wait-s",
                "0.3",
            ],
        )
    assert r.exit_code == 0, r.output + r.stderr
    rows = [ln for ln in r.stdout.splitlines() if "0xCAF" in ln]
    assert len(rows) == 2
    assert "│    5 │" in rows[0] and "0xBEEF" in rows[0] and "none" in rows[0]
    assert "│    9 │" in rows[1] and "vertical-axis" in rows[1]


def test_an_empty_bus_and_usage_errors():
    r = CliRunner().invoke(
        cli,
        [
            "scan",
            "--interface",
            "virtual",
            "--channel",
            "nobody-here",
            "--json",
            "--wait-s",
            "0.05",
        ],
    )
    assert r.exit_code == 0 and json.loads(r.stdout) == {"nodes": []}
    r = CliRunner().invoke(cli, ["scan", "--sim"])
    assert r.exit_code == 2
    assert [ln for ln in r.stderr.splitlines() if ln.startswith("error:")] == [
        "error: --sim and --machine go together (the machine file says which drives to "
        "simulate) (see 'canfftune scan --help')"
    ]
