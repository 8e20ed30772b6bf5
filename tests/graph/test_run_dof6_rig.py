"""`msbs run --dof 6 --rig HOST:PORT`: the 6-DOF bridge in place of sixdof_plant_sim and
sixdof_pose_sensor, the estimator and the controller as in `msbs run --dof 6`; its
layouts, and a rig it refuses (a one-coil rig: `rig_emulator` of the x axis, started as a
process) ending the run before step 0 with exit 2 and the reason named.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import wait_for_line
from test_run_rig import free_udp_port

from msbs_bringup import cli
from msbs_bringup.node_registry import sixdof_layout
from msbs_bringup.processes import executable
from msbs_rig import emulator_cli
from msbs_rig import protocol as rp


def dry_run(capsys: pytest.CaptureFixture[str], *args: str) -> list[list[str]]:
    assert cli.main(["run", "--dof", "6", "--dry-run", *args]) == 0
    return [line.split() for line in capsys.readouterr().out.splitlines()]


def test_the_rig_layouts_put_the_bridge_in_place_of_plant_and_pose_sensor() -> None:
    assert sixdof_layout("all", rig=True) == (("disturbance_estimator", "controller", "plant"),)
    assert sixdof_layout("pairs", rig=True) == (("plant",), ("disturbance_estimator", "controller"))
    assert sixdof_layout("none", rig=True) == (
        ("plant",),
        ("disturbance_estimator",),
        ("controller",),
    )


def test_dry_run_composes_the_bridge_with_the_estimator_and_controller(
    capsys: pytest.CaptureFixture[str],
) -> None:
    (argv,) = dry_run(capsys, "--rig", "10.1.2.3:47999", "--set", "key_file=/k/rig.key")
    assert Path(argv[0]).name == "loop_container"
    assert argv[argv.index("--nodes") + 1] == (
        "sixdof_estimator,sixdof_controller,sixdof_hardware_bridge"
    )
    for p in ("plant:rig_address:=10.1.2.3", "plant:rig_port:=47999", "plant:lockstep:=false"):
        assert p in argv, (p, argv)
    assert not any("duration:=" in a for a in argv)  # the rig steps as long as it runs
    lines = dry_run(capsys, "--rig", "10.1.2.3:47999", "--compose", "none")
    assert [Path(a[0]).name for a in lines] == [
        "sixdof_hardware_bridge",
        "sixdof_estimator",
        "sixdof_controller",
    ]


def test_rig_with_lockstep_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["run", "--dof", "6", "--dry-run", "--lockstep", "--rig", "h:1"]) == 2
    assert "--rig with --dof 6 runs in real time only" in capsys.readouterr().err


def test_the_6dof_emulator_command_line_refuses_what_it_lacks() -> None:
    ap = emulator_cli.build_parser()
    cfg = emulator_cli.config6_from_args(ap.parse_args(["--dof", "6", "--scenario", "y-step"]))
    assert cfg.scenario == "y-step"
    for argv, said in (
        (["--dof", "6", "--inject", "--host-gone", "5"], "--inject, --host-gone: not offered"),
        (["--dof", "6", "--drop", "0.1", "--fault-direction", "rx"], "(tx) so far"),
        (["--dof", "6", "--scenario", "square", "--set", "nope=1"], "--set nope"),
        (["--dof", "6", "--scenario", "aero"], "--scenario aero: with --dof 6"),
    ):
        with pytest.raises(ValueError, match=re.escape(said)):
            emulator_cli.config6_from_args(ap.parse_args(argv))
    with pytest.raises(ValueError, match="a 6-DOF scenario"):
        emulator_cli.config_from_args(ap.parse_args(["--scenario", "hover"]))


@pytest.mark.slow
def test_a_one_coil_rig_is_refused_by_name(tmp_path: Path) -> None:
    """The x-axis rig (protocol version 3, one coil) answers the 6-DOF bridge: the run
    ends before step 0, exit 2, naming the refusal."""
    key = tmp_path / "rig.key"
    rp.make_key(str(key))
    host_port = free_udp_port()
    emu = subprocess.Popen(
        [
            str(executable("msbs_rig", "rig_emulator")),
            *("--port", "0", "--host-port", str(host_port), "--key-file", str(key)),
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
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "msbs_bringup.cli",
                *("run", "--dof", "6", "--duration", "1", "--timeout", "60"),
                *("--rig", f"127.0.0.1:{port}"),
                *("--set", f"key_file={key}", "--set", f"bind_port={host_port}"),
            ],
            capture_output=True,
            text=True,
            timeout=180,
        )
    finally:
        os.killpg(emu.pid, signal.SIGINT)
        emu.communicate(timeout=20)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "the 6-DOF bridge refused the rig at 127.0.0.1" in proc.stderr, proc.stderr[-2000:]
