"""`canfftune scan`: the nodes on a bus, their identity and the profiles that fit."""

from __future__ import annotations

import json
from pathlib import Path

from click.testing import CliRunner

from canfftune.config.machine import load_machine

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
    assert r.exit_code == 1 and json.loads(r.stdout) == {"nodes": []}  # nothing found: 1
    assert r.stderr.startswith("error: no node answered on virtual:nobody-here within 0.05 s")
    r = CliRunner().invoke(cli, ["scan", "--sim"])
    assert r.exit_code == 2
    assert [ln for ln in r.stderr.splitlines() if ln.startswith("error:")] == [
        "error: --sim and --machine go together (the machine file says which drives to "
        "simulate) (see 'canfftune scan --help')"
    ]


def test_two_devices_with_one_node_id_are_warned_about(tmp_path):
    m = tmp_path / "m-machine.toml"
    m.write_text(axis("a", "paper-axis.toml", 4) + axis("b", "vertical-axis.toml", 6))
    machine = load_machine(m)
    with sims(machine) as (_, bus), sims(machine, channel=bus.channel, only=("a",)):
        args = ["scan", "--interface", "virtual", "--channel", bus.channel, "--wait-s", "0.3"]
        r = CliRunner().invoke(cli, [*args, "--json"])
        table = CliRunner().invoke(cli, args)
    assert r.exit_code == 0, r.stderr
    nodes = {n["node_id"]: n for n in json.loads(r.stdout)["nodes"]}
    assert nodes[4]["answers"] == 2 and "two devices with node id 4" in nodes[4]["warning"]
    assert nodes[6]["answers"] == 1 and nodes[6]["warning"] is None
    assert table.exit_code == 0 and "warning" in table.stdout
    assert "warning: node 4: 2 answers to one request" in table.stderr
