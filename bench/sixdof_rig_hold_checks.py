"""The checks bench/bench_sixdof_rig_hold.py runs (pytest, from the bench): whether the
6-DOF rig run holds the rod in real time against the rig emulator, judged from outside the
nodes by what the emulator did (its --stats: the steps it stepped, the commands it
accepted, its watchdog and latch, the true pose of its model) and, for the whole `msbs run`,
by the run's verdict on what the rig sent back.

They are a measurement, not part of `make test`: on this 2-vCPU machine they pass in most
runs, not all (2026-12-24, load 1-2: 2-4 of 6 rounds had a failure: the rig's watchdog at
period 9, a cold host start, or the rod leaving the gap during the lift-off's rest), which
would make the suite fail at random. The bench says how often they pass.

`msbs run --dof 6 --rig`'s own process (its --dry-run argv: one loop_container of the
estimator, the controller and sixdof_hardware_bridge, handing over in-process through the
bridge's executor hand-off, rig_bridge_node.RigBridge.HANDOFF) against `rig_emulator --dof
6 --scenario liftoff --wait-for-host` (the rod on its support until the loop lifts it:
lift_start 0.5 s, over 1 s), both at 1 kHz, or at the control period the bench gives
(MSBS_RIG_HOLD_PERIOD [s]: bench_sixdof_rig_hold.py --period; docs/bridge.md, "The 6-DOF
bridge"). The emulator runs --duration of plant time and
exits; a kernel RT-throttle stall (50 ms) trips the watchdog by design, so an attempt
failing beside a measured host stall is retried (tests/host_witness.py).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import wait_for_line
from host_witness import retried_on_host_stall
from test_run_rig import free_udp_port

from msbs_bringup import cli
from msbs_bringup.processes import executable
from msbs_rig import protocol as rp

# [s]: 1 kHz unless the bench says (its --period); 2 kHz since the emulator's step costs
# 180-220 us of CPU here (434 us before: it overran).
PERIOD = float(os.environ.get("MSBS_RIG_HOLD_PERIOD", "0.001"))
DURATION = 2.5  # [s] of plant time: the lift ends at 1.5 s, then 1 s of hover
RIG_ARGS = ("--scenario", "liftoff", "--set", f"control_period={PERIOD}")


def _host_argv(
    capsys: pytest.CaptureFixture[str], rig_port: int, key: Path, host_port: int
) -> list[str]:
    """The composed run's one process, as `msbs run --dof 6 --rig` starts it."""
    assert (
        cli.main(
            [
                *("run", "--dof", "6", "--dry-run", "--rig", f"127.0.0.1:{rig_port}"),
                *RIG_ARGS,
                *("--set", f"key_file={key}", "--set", f"bind_port={host_port}"),
            ]
        )
        == 0
    )
    (line,) = capsys.readouterr().out.splitlines()
    argv = line.split()
    assert Path(argv[0]).name == "loop_container", argv
    return argv


def _start(argv: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        argv,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def _stop(proc: subprocess.Popen[str]) -> str:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
    out, _ = proc.communicate(timeout=30)
    return out


@pytest.mark.slow
@retried_on_host_stall()
def test_the_composed_rig_run_holds_the_rod_at_1khz(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    key, stats = tmp_path / "rig.key", tmp_path / "stats.json"
    rp.make_key(str(key))
    host_port = free_udp_port()
    emu = _start(
        [
            str(executable("msbs_rig", "rig_emulator")),
            *("--dof", "6", "--wait-for-host", "--port", "0", "--host-port", str(host_port)),
            *RIG_ARGS,
            *("--key-file", str(key), "--duration", str(DURATION), "--stats", str(stats)),
            *("--thread-priority", "80", "--cpu-dma-latency", "0"),
        ]
    )
    host = None
    try:
        line = wait_for_line(emu, "listening on", 60.0)
        port = int(re.search(r"listening on [\d.]+:(\d+)", line).group(1))  # type: ignore[union-attr]
        host = _start(_host_argv(capsys, port, key, host_port))
        emu_out, _ = emu.communicate(timeout=120)  # it ends after DURATION of plant time
    finally:
        host_out = _stop(host) if host is not None else ""
        if emu.poll() is None:
            emu_out = _stop(emu)
    s = json.loads(stats.read_text())
    said = f"emulator: {emu_out[-1500:]}\nhost: {host_out[-1500:]}\nstats: {s}"
    steps = round(DURATION / PERIOD)
    assert s["steps"] == steps, said
    # Held: never out of the gap, nothing latched, no watchdog, every period answered
    # but a few (generous: a late answer is held by the rig's guard).
    assert s["in_gap"] and s["left_gap_at"] == -1, said
    assert s["estop_reason"] == "" and s["watchdog_trips"] == 0, said
    assert s["commands_accepted"] >= 0.9 * steps, said
    assert s["held_periods"] <= 0.1 * steps, said
    # Lifted to the 120 mm target and kept there (after the lift: within 3 mm in x, 1 mm
    # off the axis; a held run here: x 118.7-121.3 mm, |y|, |z| under 0.03 mm).
    x_lo, x_hi = s["x_range_mm"]
    assert 117.0 < x_lo <= x_hi < 123.0, said
    assert s["y_max_mm"] < 1.0 and s["z_max_mm"] < 1.0, said
    assert s["rate_hz"] > 0.9 / PERIOD, said


def _emulator(tmp_path: Path, key: Path, host_port: int, duration: float) -> subprocess.Popen[str]:
    return _start(
        [
            str(executable("msbs_rig", "rig_emulator")),
            *("--dof", "6", "--wait-for-host", "--port", "0", "--host-port", str(host_port)),
            *RIG_ARGS,
            *("--key-file", str(key), "--duration", str(duration)),
            *("--stats", str(tmp_path / "stats.json")),
            # A generous hold, as the host's real-time tests have (0.1 s): the host's first
            # cycles after step 0 came 25 ms late once (cold), which is not what is judged.
            *("--command-hold", "0.1"),
            *("--thread-priority", "80", "--cpu-dma-latency", "0"),
        ]
    )


@pytest.mark.slow
@retried_on_host_stall()
def test_the_whole_rig_run_holds_the_rod_at_1khz_and_judges_what_the_rig_did(
    tmp_path: Path,
) -> None:
    """`msbs run --dof 6 --rig` itself, its runner and monitor included (the monitor reads
    the composed process's loop trace: over DDS it took 41 % of a CPU and the rod was
    lost): the run's verdict and figures come from what the rig sent back (its pose, gap
    bit and applied voltages), and the emulator's own count agrees."""
    key = tmp_path / "rig.key"
    rp.make_key(str(key))
    host_port = free_udp_port()
    # The rig outlives the run by a second: the run ends at its own last step.
    emu = _emulator(tmp_path, key, host_port, DURATION + 1.0)
    try:
        line = wait_for_line(emu, "listening on", 60.0)
        port = int(re.search(r"listening on [\d.]+:(\d+)", line).group(1))  # type: ignore[union-attr]
        run = subprocess.run(
            [
                *(sys.executable, "-m", "msbs_bringup.cli"),
                *("run", "--dof", "6", "--json", "--duration", str(DURATION)),
                *("--rig", f"127.0.0.1:{port}", *RIG_ARGS),
                *("--set", f"key_file={key}", "--set", f"bind_port={host_port}"),
                # 10 ms, not 2 periods: the Python rig on this loaded 2-core machine sends
                # a sample 2 ms late now and then (the bridge then commands 0 V for a
                # period, and the verdict fails it), which is not what is judged here.
                *("--set", "sample_timeout=0.01"),
            ],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=300,
        )
        emu_out, _ = emu.communicate(timeout=120)
    finally:
        if emu.poll() is None:
            emu_out = _stop(emu)
    s = json.loads(run.stdout) if run.stdout.strip() else {}
    stats = json.loads((tmp_path / "stats.json").read_text())
    said = f"run: {run.stderr[-2500:]}\nemulator: {emu_out[-1000:]}\nstats: {stats}"
    steps = round(DURATION / PERIOD)
    assert run.returncode == 0 and s["verdict"]["status"] == "ok", said
    # The rig steps on until the bridge stops: a few steps past the run's last.
    assert s["held_in_gap"] and s["graph"]["steps"] >= steps, said
    # The monitor took the composed process's loop trace, not four DDS readers.
    assert set(s["graph"]["monitor_traced"]) >= {
        "/msbs/sixdof/plant/state",
        "/msbs/sixdof/c1/pose",
    }, said
    # The rig stepped the whole run and more (it outlives it), on the host's commands.
    assert stats["steps"] >= steps and stats["commands_accepted"] >= 0.9 * steps, said
    # Lifted to the 120 mm target (the rig's true pose: it falls after the host has gone).
    assert stats["x_range_mm"][1] > 117.0, said
