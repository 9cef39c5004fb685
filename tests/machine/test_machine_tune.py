"""Tuning a machine: three simulated axes on one virtual bus, failures, independent groups."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from canfftune.bus.network import network
from canfftune.config.machine import load_machine
from canfftune.motion.path import QuietReporter
from canfftune.workflow.machine import run_machine
from canfftune.workflow.run import TuneOptions
from tests.helpers import run_dir, sim_truth

from .harness import axis, cli, virtual_sims

MACHINE = Path("profiles/sim-machine.toml")
SINGLE_TUNE_KEYS = {
    "parameters",
    "stderr",
    "ci95",
    "gains",
    "fit",
    "tracking",
    "files",
    "written",
    "stored",
    "drive_state",
}


def _error_line(stderr):
    assert "Traceback" not in stderr
    lines = [ln for ln in stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, stderr
    return lines[0]


@pytest.fixture(scope="module")
def machine_run(tmp_path_factory):
    parent = tmp_path_factory.mktemp("machine")
    r = CliRunner().invoke(
        cli, ["tune", "--sim", "--machine", str(MACHINE), "--out", str(parent), "--json"]
    )
    assert r.exit_code == 0, r.output + r.stderr
    out = run_dir(parent)
    assert out.name.startswith("sim-machine-")
    return json.loads(r.stdout), out, r.stderr


def test_one_json_object_with_one_entry_per_axis(machine_run):
    doc, out, stderr = machine_run
    assert doc["machine"] == "sim-machine" and doc["ok"] is True
    assert [(a["axis"], a["node_id"], a["status"], a["motion"]) for a in doc["axes"]] == [
        ("x", 1, "tuned", "table"),
        ("z", 2, "tuned", "table"),
        ("y", 3, "tuned", "csp"),
    ]
    for entry in doc["axes"]:
        assert SINGLE_TUNE_KEYS <= set(entry), entry.keys()
        truth = sim_truth(entry["profile"])
        for k, v in truth.items():
            rel = 0.02 if k == "Mf_nm" else 0.01
            if entry["motion"] == "csp" and k == "J_kgm2":
                rel = 0.04  # the CSP capture biases J until it is refined from the tracking error
            assert entry["parameters"][k] == pytest.approx(v, rel=rel)
        assert entry["tracking"]["ratio"] >= 30
        assert Path(entry["files"]["trace"]).parent == out / entry["axis"]
        assert entry["files"]["report"] == str(out / "report.json")
    assert doc["axes"][2]["csp"][0]["cycles"] > 0 and doc["axes"][2]["csp"][0]["own_frames"]
    assert json.loads((out / "report.json").read_text()) == doc  # the one report
    # one after another: an axis starts after the one before has been disabled
    pos = {
        t: stderr.index(t)
        for t in (
            "[x] connecting to node 1",
            "[x] disabling the drive",
            "[z] connecting to node 2",
            "[z] disabling the drive",
            "[y] connecting to node 3",
        )
    }
    assert list(pos.values()) == sorted(pos.values())


def test_a_failure_stops_the_machine_and_says_which(tmp_path):
    tight = (
        Path("profiles/paper-axis.toml")
        .read_text()
        .replace("kc = 10000.0", "kc = 100.0")
        .replace("product_code = 0x00FEED01", "product_code = 0x00FEED07")
    )
    (tmp_path / "tight.toml").write_text(tight)
    m = tmp_path / "m-machine.toml"
    m.write_text(
        axis("x", "paper-axis.toml", 1)
        + f'[[axis]]\nname = "z"\nprofile = "{tmp_path / "tight.toml"}"\nnode_id = 2\n\n'
        + axis("y", "vertical-axis.toml", 3)
    )
    r = CliRunner().invoke(
        cli, ["tune", "--sim", "--machine", str(m), "--out", str(tmp_path / "o"), "--json"]
    )
    assert r.exit_code == 1
    line = _error_line(r.stderr)
    assert line.startswith("error: axis z (node 2) failed: identify failed: computed kc")
    assert "old gains restored" in line and line.endswith("x tuned, y untouched")
    doc = json.loads(r.stdout)
    assert [a["status"] for a in doc["axes"]] == ["tuned", "failed", "untouched"]
    assert doc["ok"] is False and "identify failed" in doc["axes"][1]["error"]
    assert doc["axes"][2]["error"] == 'not run: axis z failed (on_failure = "stop")'
    run = run_dir(tmp_path / "o")
    assert doc["axes"][1]["files"]["backup"] == str(run / "z" / "backup.json")
    assert Path(doc["axes"][1]["files"]["trace"]).exists()  # kept for the post-mortem
    assert doc["axes"][2]["parameters"] is None and doc["axes"][2]["files"]["trace"] is None
    assert not (run / "y").exists()


def test_continue_after_a_failure_leaves_the_failed_axis_safe(tmp_path):
    tight = Path("profiles/vertical-axis.toml").read_text().replace("kc = 20000.0", "kc = 100.0")
    (tmp_path / "tight.toml").write_text(tight)
    m = tmp_path / "m-machine.toml"
    m.write_text(
        '[machine]\non_failure = "continue"\n'
        + f'[[axis]]\nname = "z"\nprofile = "{tmp_path / "tight.toml"}"\nnode_id = 2\n\n'
        + axis("y", "paper-axis-csp-offsets.toml", 3)
    )
    machine = load_machine(m)
    with virtual_sims(machine) as (drives, bus, clock), network(bus) as net:
        drives["z"].preset_gains({"kc": 123.0})  # what an earlier commissioning left
        opts = TuneOptions(out_dir=tmp_path / "o", clock=clock)
        outcomes = run_machine(machine, net, opts, lambda *_: QuietReporter())
        z = drives["z"]
        assert z.state.name == "READY_TO_SWITCH_ON" and z.gains()["kc"] == 123.0
    assert [o.status for o in outcomes] == ["failed", "tuned"], [o.error for o in outcomes]
    assert outcomes[0].exit_code == 1 and "old gains restored" in (outcomes[0].error or "")
    y = outcomes[1]
    assert y.stream_stats and all(s["own_frames"] for s in y.stream_stats)
    assert y.result is not None and y.result.tracking is not None
    assert y.result.tracking.ratio >= 10  # the torque offsets went out in y's validation


def test_independent_axes_move_together_with_the_same_results(tmp_path):
    m = tmp_path / "g-machine.toml"
    m.write_text(
        axis("x", "paper-axis.toml", 1, 'independent = "g"')
        + axis("z", "vertical-axis.toml", 2, 'independent = "g"')
    )
    machine = load_machine(m)
    assert len(machine.batches()) == 1
    alone: list[bool] = []

    def reporter(a, is_alone):
        alone.append(is_alone)
        return QuietReporter()

    with virtual_sims(machine) as (_, bus, clock), network(bus) as net:
        opts = TuneOptions(out_dir=tmp_path / "o", clock=clock)
        outcomes = run_machine(machine, net, opts, reporter)
    assert [o.status for o in outcomes] == ["tuned", "tuned"], [o.error for o in outcomes]
    for o in outcomes:  # as accurate as one after another (the drives share one wire and run
        # on their own clocks: a noisy axis' numbers are not the same to the digit)
        assert o.result is not None and o.result.outcome is not None
        got = o.result.outcome.ident.values()
        for k, v in sim_truth(o.axis.profile_path).items():
            assert got[k] == pytest.approx(v, rel=0.02 if k == "Mf_nm" else 0.01), k
    assert alone == [False, False]  # started as a group, not one by one


def test_a_bad_machine_file_is_one_error_line(tmp_path):
    m = tmp_path / "m-machine.toml"
    m.write_text(axis("x", "paper-axis.toml", 1) + axis("z", "vertical-axis.toml", 1))
    r = CliRunner().invoke(cli, ["tune", "--sim", "--machine", str(m), "--json"])
    assert r.exit_code == 1 and r.stdout == ""
    assert _error_line(r.stderr) == (
        f"error: {m}: axis[1].node_id = 1: axis 'x' is on the same node; one bus, one node per id"
    )
