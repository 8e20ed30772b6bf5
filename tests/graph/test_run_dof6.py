"""`msbs run --dof 6 --lockstep` (msbs_bringup.run_dof6): the four 6-DOF node processes
started from the registry give `msbs sim --dof 6`'s JSON for the same settings (the
lockstep graph is the offline loop; the lift-off from the support too), and what the 6-DOF
graph does not take is refused (exit 2), a node's start-up refusal included, naming why.
A process stuck in its teardown after its final reports does not fail a run (lockstep or
real time), as in the one-axis run.

Each run is a `msbs` process of its own: the runner claims its own DDS domain and exports
it, which must not leak into this test process.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
from pathlib import Path
from typing import Any

import pytest
from conftest import child_processes, unclean_exits, wait_until

from msbs_report.verdict import EXIT_OK, EXIT_REFUSED

# What the graph reports of its own (run_dof6's docstring): timing, and figures reported
# through diagnostics or computed from the states.
OWN = {"wall_s", "cpu_s", "real_time_factor", "real_time_factor_cpu", "table_nodes", "graph"}


def _msbs(*argv: str, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    exe = shutil.which("msbs")
    assert exe, "msbs is not on PATH (run the tests through scripts/in-env)"
    return subprocess.run(
        [exe, *argv], capture_output=True, text=True, timeout=timeout, check=False
    )


def _graph_and_offline(*case: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """The JSON of `msbs run --lockstep` and of `msbs sim` for the same `case`, the
    graph's checked equal to the offline one but for its own figures (OWN, and the two
    reported to 6 digits or from the states' omega: compared here to rounding)."""
    ran = _msbs("run", "--lockstep", *case)
    assert ran.returncode == EXIT_OK, ran.stderr[-2000:]
    graph: dict[str, Any] = json.loads(ran.stdout)
    sim = _msbs("sim", *case)
    assert sim.returncode == EXIT_OK, sim.stderr[-2000:]
    offline: dict[str, Any] = json.loads(sim.stdout)
    info = graph["graph"]
    assert unclean_exits(info) == {}, info
    print(f"msbs run {' '.join(case)} --lockstep: {info['steps']} steps in {info['wall_s']:.1f} s")
    keys = (set(graph) | set(offline)) - OWN
    differ = {k: (graph.get(k), offline.get(k)) for k in keys if graph.get(k) != offline.get(k)}
    # Reported to 6 digits, and roll's rate from the states' omega (to rounding): below.
    assert set(differ) <= {"condition_number_max", "roll"}, differ
    assert graph["axes"] == offline["axes"]  # every axis's swing, rms, coil voltage
    assert graph["condition_number_max"] == pytest.approx(offline["condition_number_max"], 1e-5)
    assert graph["roll"]["final_rad"] == offline["roll"]["final_rad"]
    assert graph["roll"]["rate_max_rad_s"] == pytest.approx(offline["roll"]["rate_max_rad_s"])
    return graph, offline


def test_run_dof6_lockstep_gives_the_offline_json() -> None:
    graph, _ = _graph_and_offline(
        "--dof", "6", "--scenario", "y-step", "--duration", "1.2", "--json"
    )
    assert graph["graph"]["steps"] == 2400
    assert graph["axes"]["y"]["swing_mm"] > 0.3  # the 0.05 N step moved the rod


def test_run_dof6_lockstep_lift_off_gives_the_offline_json() -> None:
    # The rod on its support, lifted from 0.5 s along the 1 s ramp: 1.6 s hold the lift-off
    # and the rise to within 5 % of the lift (docs/model-6dof.md Section 18).
    graph, offline = _graph_and_offline(
        "--dof", "6", "--scenario", "liftoff", "--duration", "1.6", "--json"
    )
    assert graph["graph"]["steps"] == 3200
    lift = graph["liftoff"]
    assert lift == offline["liftoff"]  # lift-off time, contacts, rise, deviations, voltages
    assert 0.0 < lift["liftoff_s"] < 1.0 and lift["touchdowns"] >= 1, lift
    assert lift["lift_height_mm"] == pytest.approx(5.0, abs=0.01)


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (("--late-limit", "101"), "--late-limit 101"),  # real time (run_dof6_realtime)
        (("--lockstep", "--set", "lateral_k_d=0"), "the z axis has an eigenvalue"),
        (("--lockstep", "--set", "no_such_thing=1"), "no_such_thing"),
        # The support and the lift-off reference are the nodes' (below); a bad value is
        # refused by the node that declares it.
        (("--lockstep", "--set", "support_notch=2"), "support_notch"),
    ],
)
def test_run_dof6_refusals_name_why(argv: tuple[str, ...], says: str) -> None:
    ran = _msbs("run", "--dof", "6", "--duration", "0.2", *argv, timeout=120.0)
    assert ran.returncode == EXIT_REFUSED, (ran.returncode, ran.stderr[-2000:])
    assert says in ran.stderr, ran.stderr[-2000:]


def test_run_dof6_gives_the_support_to_the_plant_and_the_lift_to_the_controller() -> None:
    ran = _msbs(
        "run", "--dof", "6", "--lockstep", "--set", "support=edges", "--set", "lift_time=0.8",
        "--duration", "0.2", "--dry-run", timeout=120.0,
    )  # fmt: skip
    assert ran.returncode == EXIT_OK, ran.stderr[-2000:]
    lines = {line.split()[0].rsplit("/", 1)[-1]: line for line in ran.stdout.splitlines()}
    assert "-p support:=edges" in lines["sixdof_plant_sim"], lines
    assert "-p lift_time:=0.8" in lines["sixdof_controller"], lines


# (the run's options, the plant's process, a word of its command line): the lockstep run,
# one process per node; the real-time run in pairs at 1 kHz, the layout that holds the rod
# on this 2-vCPU machine with a process per side (docs/model-6dof.md Section 17).
TEARDOWN_CASES = {
    "lockstep": (("--lockstep", "--duration", "0.3"), "plant", "sixdof_plant_sim"),
    "real time": (
        ("--compose", "pairs", "--late-limit", "100", "--set", "control_period=0.001"),
        "plant+pose_sensor",
        "sixdof_plant_sim",  # loop_container --nodes sixdof_plant_sim,sixdof_pose_sensor
    ),
}


def _stopped_in_teardown(tmp_path: Path, case: str) -> tuple[int, str, str, bool]:
    """One run of `case` (TEARDOWN_CASES) whose plant process is stopped (SIGSTOP) the
    moment its log says each of its nodes' final reports was acknowledged
    (msbs_graph.shutdown.final_report's last line): a teardown that hangs, as the CI run's
    did. The exit code, stdout, stderr, and whether the stop came in time (the process was
    still running when it came)."""
    options, process, mark = TEARDOWN_CASES[case]
    exe = shutil.which("msbs")
    assert exe, "msbs is not on PATH (run the tests through scripts/in-env)"
    tmp_path.mkdir()
    out, err = tmp_path / "out.json", tmp_path / "err.txt"
    argv = [exe, "run", "--dof", "6", "--duration", "1.0", *options, "--json"]
    # A domain of the run's own (it claims one when ROS_DOMAIN_ID is unset): the process
    # killed here vanishes unannounced, and its endpoints stay listed in its domain for
    # Fast DDS's 20 s lease, where the session's next runs would meet them.
    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
    with out.open("w") as o, err.open("w") as e:
        run = subprocess.Popen(argv, stdout=o, stderr=e, start_new_session=True, env=env)
    try:
        said = re.compile(r"node logs in (\S+)")
        assert wait_until(lambda: said.search(err.read_text()) is not None, 120.0), err.read_text()[
            -2000:
        ]
        match = said.search(err.read_text())
        assert match is not None
        log = Path(match.group(1)) / f"{process}.log"

        def plant() -> int | None:
            pids = [p for p, cmd in child_processes(run.pid).items() if mark in cmd]
            return pids[0] if pids else None

        assert wait_until(lambda: plant() is not None, 120.0), "no plant process"
        pid = plant()
        assert pid is not None
        nodes = len(process.split("+"))

        def reported() -> bool:
            return log.exists() and log.read_text().count("shutting down; sent:") >= nodes

        assert wait_until(reported, 120.0, 0.005), (
            log.read_text()[-2000:] if log.exists() else "no plant log"
        )
        try:
            os.kill(pid, signal.SIGSTOP)
            in_time = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
        except (ProcessLookupError, FileNotFoundError):
            in_time = False
        code = run.wait(timeout=120)
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
            run.wait()
    return code, out.read_text(), err.read_text(), in_time


@pytest.mark.parametrize("case", TEARDOWN_CASES)
def test_a_plant_stuck_in_its_teardown_after_its_final_report_does_not_fail_the_run(
    tmp_path: Path, case: str
) -> None:
    """A CI run saw the 6-DOF plant hang in rclpy's destroy_node (the middleware's teardown)
    after its final report; its faulthandler ended it with exit code 1 (msbs.runtime.stacks)
    and the run exited 1 with every result in, where the one-axis runner says so and does
    not fail the run. Now both 6-DOF runners apply the same rule: the plant's process,
    stopped where that hang was and killed by the runner, is named on stderr and in the
    graph's `teardown_exit_codes`, and the run exits 0 with its JSON whole. The stop must
    land in the 0.35 s teardown: a process already gone when it came is tried again."""
    _, process, _ = TEARDOWN_CASES[case]
    missed = 0
    for attempt in range(3):
        code, out, err, in_time = _stopped_in_teardown(tmp_path / f"attempt-{attempt}", case)
        if in_time:
            break
        missed += 1
    assert missed < 3, f"the plant had finished its teardown before the stop, 3 times: {err}"
    assert code == EXIT_OK, err[-3000:]
    graph = json.loads(out)
    info = graph["graph"]
    assert info["teardown_exit_codes"] == {process: -signal.SIGKILL}, info
    assert info["exit_codes"][process] == -signal.SIGKILL and unclean_exits(info) == {}, info
    assert f"{process} exited with -9 after its final report: its teardown failed" in err
    assert f"{process} did not stop on SIGINT or SIGTERM and was killed" in err  # and where
    assert graph["axes"]["x"]["held_in_gap"], graph
