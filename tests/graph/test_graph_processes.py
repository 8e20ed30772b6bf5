"""The node graph as separate processes, started by `msbs run` exactly as `ros2 run`
starts them (install/lib/<pkg>/<exe> --ros-args -p ...), without ros2cli or launch."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from conftest import unclean_exits, wait_for_line
from host_witness import retried_on_host_stall

from msbs.loop.simulator import settings, simulate

pytestmark = pytest.mark.slow


def msbs_run(*args: str, timeout: float = 240.0) -> tuple[int, dict[str, Any], str]:
    proc = subprocess.run(
        [sys.executable, "-m", "msbs_bringup.cli", "run", "--json", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    summary = json.loads(proc.stdout) if proc.stdout.strip() else {}
    return proc.returncode, summary, proc.stderr


@retried_on_host_stall()
def test_real_time_graph_keeps_the_rod_in_the_gap() -> None:
    duration = 3.0
    # PID: on a loaded 2-core machine the commands often arrive a period late, which the
    # DFCF tuned for the paper's one-sample delay tolerates less well (docs/graph.md).
    # SCHED_FIFO where the machine allows it (root or CAP_SYS_NICE; refused: a warning and
    # normal scheduling), as a rig runs: with other work keeping both cores busy, normal
    # scheduling does not hold 2 kHz across four processes (BENCHMARKS.md). Separate
    # processes are asked for (the default composes the loop: msbs_bringup.run_defaults):
    # the rig split, plant side and control side; one process per node at SCHED_FIFO took
    # ~1.8 of the 2 CPUs, past the kernel's real-time budget (95 %), which then stopped
    # every FIFO task for ~50 ms at a time (tests/graph/test_realtime_faults.py). The
    # late-command limit is off: how many came late is measured, not tested.
    code, s, err = msbs_run(
        "--scenario",
        "square",
        "--controller",
        "pid",
        "--duration",
        str(duration),
        "--set",
        "thread_priority=50",
        "--compose",
        "pairs",
        "--late-limit",
        "100",
    )
    assert code == 0, err[-3000:]
    assert s["compose"] == "pairs" and s["verdict"]["status"] == "ok", s["verdict"]
    steps = round(duration / 0.0005)
    nodes = s["nodes"]
    print(
        f"real time, separate processes: plant {nodes['plant']['mean_rate_hz']} Hz, "
        f"CCD stream at the controller {s['position_rate_hz']} Hz, "
        f"deadline misses {nodes['plant']['deadline_misses']}, late commands "
        f"{nodes['plant']['late_commands']}, swing {s['swing_mm']:.2f} mm"
    )
    # The runner waited for every node's final report (its counts cover the whole run).
    assert "final_reports_missing" not in s, s["final_reports_missing"]
    assert int(nodes["plant"]["sent:/msbs/plant/state"]) == steps  # it ran to the end
    # The runner's reliable monitor normally sees every state; a loaded machine may cost
    # it a burst (the recorder's loss is tested with the recorder).
    assert s["steps"] >= 0.95 * steps
    assert s["held_in_gap"] and 0.0 < s["x_min_m"] < s["x_max_m"] < 0.24
    # Every real-time summary says how many commands came in time and how many cycles
    # the controller held its safe output: from the nodes' final reports (None when a
    # report covering the whole run did not arrive, rather than an early count).
    assert "commands_in_time_pct" in s and "safe_output_cycles" in s
    if int(nodes["plant"].get("step", -1)) >= steps - 1:
        late, stepped = int(nodes["plant"]["late_commands"]), int(nodes["plant"]["step"])
        assert s["commands_in_time_pct"] == pytest.approx(100.0 * (stepped - late) / stepped)
    else:
        assert s["commands_in_time_pct"] is None
    # The sensor stream: at most one sample per plant step (the rest are steps it was too
    # busy to see, counted); its rate depends on the machine's load and is reported above.
    ccd = nodes["ccd_sensor"]
    sent = int(ccd["sent:/msbs/ccd/position"])
    assert 0 < sent <= steps and sent + int(ccd["skipped_samples"]) <= steps
    assert 0 < s["positions_controlled"] <= sent
    assert unclean_exits(s) == {}


def test_lockstep_processes_equal_the_simulator() -> None:
    code, s, err = msbs_run(
        "--lockstep", "--scenario", "square", "--controller", "dfcf", "--duration", "2.0"
    )
    assert code == 0, err[-3000:]
    sim = simulate(settings("paper-sim", "square", "dfcf"), 2.0).metrics()
    print(f"lockstep, separate processes: {s['steps_per_s']:.0f} steps/s")
    assert s["complete"] and s["steps"] == 4000
    assert s["swing_mm"] == pytest.approx(sim["swing_mm"], rel=1e-9)
    assert s["estimate_error_rms_N"] == pytest.approx(sim["estimate_error_rms_N"], rel=1e-9)
    # Period k's voltage is in state k+1; the last period's is not seen (held): ~1e-5.
    assert s["voltage_rms_V"] == pytest.approx(sim["voltage_rms_V"], rel=1e-2)
    assert s["nodes"]["plant"]["lockstep_timeouts"] == "0"


def test_bad_settings_fail_before_anything_starts() -> None:
    code, _s, err = msbs_run("--set", "k_p=-1", "--duration", "1")
    assert code == 2 and "k_p" in err and "range" in err
    code, _s, err = msbs_run("--set", "no_such=1", "--duration", "1")
    assert code == 2 and "no_such" in err


def test_each_executable_runs_alone_and_stops_cleanly_on_sigint_and_sigterm(
    workspace: Path,
) -> None:
    for pkg, exe, sig in (
        ("msbs_plant", "plant_sim", signal.SIGINT),
        ("msbs_plant", "ccd_sensor", signal.SIGTERM),
        ("msbs_estimator", "disturbance_estimator", signal.SIGINT),
        ("msbs_controller", "dfcf_controller", signal.SIGTERM),
    ):
        path = workspace / "install" / "lib" / pkg / exe
        proc = subprocess.Popen(
            [str(path), "--ros-args", "-p", "preset:=rig"],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        first = wait_for_line(proc, "started (")  # up, signal handlers set
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=15)
        out = first + out
        assert proc.returncode == 0, out
        assert "Traceback" not in out, out
        assert "shutting down; sent:" in out, out


def test_a_refused_start_up_parameter_exits_with_a_message(workspace: Path) -> None:
    path = workspace / "install" / "lib" / "msbs_controller" / "dfcf_controller"
    proc = subprocess.run(
        [str(path), "--ros-args", "-p", "compensation:=sideways"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 2
    assert "compensation" in proc.stderr and "Traceback" not in proc.stderr
