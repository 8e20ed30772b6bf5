"""`msbs run --rig HOST:PORT`: the hardware bridge in place of plant_sim and ccd_sensor,
the rest of the graph unchanged; against a `rig_emulator` process in lockstep, the run
reaches its last step and records a bag.

The runner claims its own DDS domain; the emulator talks UDP on loopback ports picked
free for the test.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import unclean_exits, wait_for_line

import msbs_bag as bag
from msbs.loop.simulator import settings
from msbs_bag import meta as bag_meta
from msbs_bringup import cli
from msbs_bringup.node_params import commands, node_parameters
from msbs_bringup.node_registry import graph_layout
from msbs_bringup.processes import executable
from msbs_rig import protocol as rp

DT = 0.0005


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def dry_run(capsys: pytest.CaptureFixture[str], *args: str) -> list[list[str]]:
    assert cli.main(["run", "--dry-run", *args]) == 0
    return [line.split() for line in capsys.readouterr().out.splitlines()]


def test_rig_starts_the_bridge_instead_of_plant_and_ccd(capsys: pytest.CaptureFixture[str]) -> None:
    lines = dry_run(capsys, "--rig", "10.1.2.3:47999", "--lockstep", "--set", "key_file=/k/rig.key")
    exes = [Path(argv[0]).name for argv in lines]
    assert exes == ["hardware_bridge", "disturbance_estimator", "dfcf_controller", "balance"]
    bridge = lines[0]
    for p in (
        "rig_address:=10.1.2.3",
        "rig_port:=47999",
        "key_file:=/k/rig.key",
        "lockstep:=true",
        "wait_for:=msbs_run_monitor,balance",
    ):
        assert p in bridge, (p, bridge)
    assert not any("duration:=" in a for a in bridge)  # the rig steps as long as it runs
    # The rest of the graph gets what it gets without --rig.
    sim = dry_run(capsys, "--lockstep")
    assert [Path(a[0]).name for a in sim] == [
        "plant_sim",
        "ccd_sensor",
        "disturbance_estimator",
        "dfcf_controller",
        "balance",
    ]
    assert lines[1:] == sim[2:]


@pytest.mark.parametrize(
    "compose,groups",
    [
        ("pairs", [("plant",), ("disturbance_estimator", "controller"), ("balance",)]),
        ("all", [("plant", "disturbance_estimator", "controller"), ("balance",)]),
    ],
)
def test_composed_rig_layouts_put_the_bridge_in_the_plants_place(
    compose: str, groups: list[tuple[str, ...]]
) -> None:
    assert list(graph_layout(compose, rig=True)) == groups
    values = settings("paper-sim", "square", "dfcf", {})
    params = node_parameters(values, {"rig_address": "127.0.0.1"}, rig=True)
    cmds = commands(params, compose, rig=True)
    # Processes are named by their node names, as without --rig (the bridge's is plant).
    assert [name for name, _argv in cmds] == ["+".join(g) for g in groups]
    if compose == "all":
        argv = cmds[0][1]
        assert Path(argv[0]).name == "loop_container"
        assert argv[argv.index("--nodes") + 1] == (
            "hardware_bridge,disturbance_estimator,controller"
        )


@pytest.mark.parametrize("text", ["47100", "host:", ":47100", "host:0", "host:70000", "host:port"])
def test_a_bad_rig_address_is_refused_naming_the_option(
    text: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["run", "--dry-run", "--rig", text]) == 2
    err = capsys.readouterr().err
    assert f"--rig {text!r}: expected HOST:PORT" in err


@pytest.mark.slow
@pytest.mark.parametrize("compose", ["none", "all"])
def test_run_on_the_rig_emulator_reaches_its_steps_and_records_a_bag(
    tmp_path: Path, compose: str
) -> None:
    """Separate processes, and the bridge composed with the estimator and the controller
    in loop_container."""
    key = tmp_path / "rig.key"
    rp.make_key(str(key))
    host_port = free_udp_port()
    duration = 1.5  # past metrics.SETTLE_S (1 s), so the metrics have samples
    steps = round(duration / DT)
    # Lockstep: the emulator waits for each command (generously: the machine is shared),
    # for longer than the run needs; the test stops it.
    emu = subprocess.Popen(
        [
            str(executable("msbs_rig", "rig_emulator")),
            "--preset",
            "paper-sim",
            "--scenario",
            "square",
            "--mode",
            "lockstep",
            "--lockstep-timeout",
            "5",
            "--duration",
            str(4 * duration),
            "--port",
            "0",
            "--host-port",
            str(host_port),
            "--key-file",
            str(key),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        line = wait_for_line(emu, "listening on", 60.0)
        port = int(re.search(r"listening on [\d.]+:(\d+)", line).group(1))  # type: ignore[union-attr]
        out = tmp_path / "bag"
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "msbs_bringup.cli",
                "run",
                "--rig",
                f"127.0.0.1:{port}",
                "--lockstep",
                # The host's choice, which reaches no node on a rig: the rig's load is
                # its own (the emulator's square), so the summary must not claim this.
                "--scenario",
                "step",
                "--duration",
                str(duration),
                "--bag",
                str(out),
                "--json",
                "--quiet",
                "--set",
                f"key_file={key}",
                "--set",
                f"bind_port={host_port}",
                "--set",
                "sample_timeout=10",
                "--timeout",
                "600",
                "--compose",
                compose,
            ],
            capture_output=True,
            text=True,
            timeout=900,
            cwd=tmp_path,
        )
    finally:
        os.killpg(emu.pid, signal.SIGINT)
        try:
            emu.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(emu.pid, signal.SIGKILL)
            emu.wait()
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads(proc.stdout)
    assert s["failure"] is None and s["rig"] == f"127.0.0.1:{port}"
    # The rig decided the load; the protocol does not say which: "rig", never the host's
    # --scenario (issue 25: the summary said "step" for the emulator's square load).
    assert s["scenario"] == "rig", s["scenario"]
    assert "scenario rig (the rig's own load" in str(bag_meta.read(out)["command"])
    assert s["complete"] and s["steps"] == steps and s["held_in_gap"], s
    # The rig's square load under DFCF, seen through the bridge: a swing of a few mm.
    assert s["swing_mm"] is not None and 0 < s["swing_mm"] < 20, s["swing_mm"]
    loop = (
        ["plant", "disturbance_estimator", "controller"]
        if compose == "none"
        else ["plant+disturbance_estimator+controller"]
    )
    assert set(s["exit_codes"]) == {*loop, "balance", "recorder"}
    assert unclean_exits(s) == {}, s["exit_codes"]
    # The bridge published the positions itself (no ccd_sensor), the controller took them.
    assert "ccd_sensor" not in {n.rsplit("/", 1)[-1] for n in s["nodes"]}
    assert s["positions_sent"] is not None and s["positions_sent"] >= steps
    # The bag holds every step of the run, recorded by the runner's recorder.
    assert s["recording"]["lost"] == {}
    info = bag.bag_info(out)
    assert info.complete and info.topics["/msbs/plant/state"].count >= steps
    state = bag.read_series(out, ["/msbs/plant/state"])["/msbs/plant/state"]
    assert state["step"][:steps].tolist() == list(range(steps))
