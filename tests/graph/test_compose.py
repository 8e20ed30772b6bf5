"""Composed processes: the loop_container executable, `msbs run --compose none|pairs|all`
(commands, parameter union, lockstep results equal to `msbs sim` in every layout) and a
real-time composed run under SCHED_FIFO with the loop's own latency figures.

Every process runs on this pytest run's private ROS domain (tests/conftest.py), with its
logs (`--quiet`) under the test's tmp_path.
"""

from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import unclean_exits, wait_for_line

from msbs.loop.simulator import settings, simulate
from msbs_bringup.node_params import commands
from msbs_bringup.node_registry import LAYOUTS, NODES
from msbs_bringup.processes import RunError

NODE_NAMES = [name for _pkg, _exe, name, _target in NODES]
LOOP = "plant+ccd_sensor+disturbance_estimator+controller"


def env_for(domain: int) -> dict[str, str]:
    return {
        **os.environ,
        "ROS_DOMAIN_ID": str(domain),
        "PYTHONUNBUFFERED": "1",
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
    }


def msbs(
    cwd: Path, domain: int, *args: str, timeout: float = 120.0
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "msbs_bringup.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        env=env_for(domain),
    )


def msbs_run_json(cwd: Path, domain: int, *args: str) -> dict[str, Any]:
    proc = msbs(cwd, domain, "run", "--json", "--quiet", *args)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout)


def container(workspace: Path) -> Path:
    path = workspace / "install" / "lib" / "msbs_bringup" / "loop_container"
    assert os.access(path, os.X_OK), f"{path} is not installed (make build)"
    return path


# ------------------------------------------------------------- loop_container --nodes


@pytest.mark.parametrize(
    "nodes,problem",
    [
        ("foo", "unknown: foo"),
        ("plant,sensor", "unknown: sensor"),
        ("plant,plant", "given twice: plant"),
        ("ccd_sensor,controller,ccd_sensor", "given twice: ccd_sensor"),
        ("", "no node names"),
        (",", "no node names"),
    ],
)
def test_loop_container_refuses_bad_nodes(
    workspace: Path, ros_domain_id: int, nodes: str, problem: str
) -> None:
    proc = subprocess.run(
        [str(container(workspace)), "--nodes", nodes, "--ros-args", "-p", "preset:=rig"],
        capture_output=True,
        text=True,
        timeout=60,
        env=env_for(ros_domain_id),
    )
    assert proc.returncode == 2, proc.stderr
    assert f"--nodes {nodes!r}" in proc.stderr and problem in proc.stderr, proc.stderr
    assert ", ".join(NODE_NAMES) in proc.stderr  # it says which names exist
    assert "Traceback" not in proc.stderr


def test_loop_container_needs_nodes(workspace: Path, ros_domain_id: int) -> None:
    proc = subprocess.run(
        [str(container(workspace)), "--ros-args", "-p", "preset:=rig"],
        capture_output=True,
        text=True,
        timeout=60,
        env=env_for(ros_domain_id),
    )
    assert proc.returncode == 2 and "--nodes" in proc.stderr and "required" in proc.stderr


@pytest.mark.parametrize(
    "exe", [("msbs_bringup", "loop_container"), ("msbs_controller", "dfcf_controller")]
)
def test_an_out_of_range_thread_priority_exits_with_a_message(
    workspace: Path, ros_domain_id: int, exe: tuple[str, str]
) -> None:
    argv = [str(workspace / "install" / "lib" / exe[0] / exe[1])]
    if exe[1] == "loop_container":
        argv += ["--nodes", "disturbance_estimator,controller"]
    proc = subprocess.run(
        [*argv, "--ros-args", "-p", "thread_priority:=100"],
        capture_output=True,
        text=True,
        timeout=60,
        env=env_for(ros_domain_id),
    )
    assert proc.returncode == 2, proc.stderr
    assert "thread_priority" in proc.stderr and "out of range" in proc.stderr
    assert "[0, 99]" in proc.stderr and "Traceback" not in proc.stderr


def test_loop_container_runs_its_nodes_and_stops_cleanly(
    workspace: Path, ros_domain_id: int
) -> None:
    proc = subprocess.Popen(
        [
            str(container(workspace)),
            "--nodes",
            "plant,ccd_sensor",
            "--ros-args",
            "-p",
            "preset:=rig",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env_for(ros_domain_id),
    )
    try:
        first = wait_for_line(proc, "started (")  # up, signal handlers set
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
        out = first + out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out
    assert "Traceback" not in out, out
    # Each node kept its own name and logged its own final counts.
    lines = [ln for ln in out.splitlines() if "shutting down; sent:" in ln]
    assert len(lines) == 2, out
    assert any("[plant]" in ln and "/msbs/plant/state=" in ln for ln in lines), out
    assert any("[ccd_sensor]" in ln and "/msbs/ccd/position=" in ln for ln in lines), out


# -------------------------------------------------------------- msbs run --compose


def _dry_run(tmp_path: Path, domain: int, compose: str, *extra: str) -> list[list[str]]:
    proc = msbs(tmp_path, domain, "run", "--dry-run", "--compose", compose, *extra)
    assert proc.returncode == 0, proc.stderr
    return [shlex.split(line) for line in proc.stdout.splitlines() if line.strip()]


def _params(argv: list[str]) -> dict[str, str]:
    i = argv.index("--ros-args")
    rest = argv[i + 1 :]
    assert rest[::2] == ["-p"] * (len(rest) // 2) and len(rest) % 2 == 0, argv
    out = {}
    for item in rest[1::2]:
        k, v = item.split(":=", 1)
        assert k not in out, f"{k} given twice in {argv}"
        out[k] = v
    return out


SETTINGS = (
    "--lockstep",
    "--scenario",
    "random",
    "--controller",
    "leso",
    "--set",
    "thread_priority=10",
    "--set",
    "lock_memory=true",
    "--set",
    "stale_timeout=3",
    "--set",
    "ccd_noise=1e-6",
)


@pytest.mark.parametrize("compose", ["pairs", "all"])
def test_dry_run_prints_loop_container_commands_with_the_union_of_parameters(
    tmp_path: Path, ros_domain_id: int, compose: str
) -> None:
    apart = _dry_run(tmp_path, ros_domain_id, "none", *SETTINGS)
    assert [Path(a[0]).name for a in apart] == [exe for _p, exe, _n, _t in NODES]
    per_node = dict(zip(NODE_NAMES, (_params(a) for a in apart), strict=True))
    assert all(
        p["thread_priority"] == "10" and p["lock_memory"] == "true" for p in per_node.values()
    )
    got = _dry_run(tmp_path, ros_domain_id, compose, *SETTINGS)
    groups = LAYOUTS[compose]
    assert len(got) == len(groups)
    for argv, group in zip(got, groups, strict=True):
        if group == ("balance",):  # not in the loop: a process of its own in every layout
            assert Path(argv[0]).name == "balance" and _params(argv) == per_node["balance"]
            continue
        assert argv[0].endswith("/install/lib/msbs_bringup/loop_container"), argv
        assert argv[1:3] == ["--nodes", ",".join(group)] and argv[3] == "--ros-args"
        union: dict[str, str] = {}
        for name in group:
            union.update(per_node[name])
        assert _params(argv) == union, group
    if compose == "pairs":
        assert [g for a in got[:2] for g in a[2:3]] == [
            "plant,ccd_sensor",
            "disturbance_estimator,controller",
        ]
        # A parameter of one node only goes to its own process.
        assert "stale_timeout" in _params(got[1]) and "stale_timeout" not in _params(got[0])
        assert "ccd_noise" in _params(got[0]) and "ccd_noise" not in _params(got[1])
    else:
        assert got[0][2] == "plant,ccd_sensor,disturbance_estimator,controller"


def _hand_params(**over: dict[str, object]) -> dict[str, dict[str, object]]:
    params: dict[str, dict[str, object]] = {
        name: {"preset": "paper-sim", "lockstep": True, "thread_priority": 10}
        for name in NODE_NAMES
    }
    for name, extra in over.items():
        params[name].update(extra)
    return params


def test_commands_refuse_a_group_whose_nodes_disagree() -> None:
    params = _hand_params(ccd_sensor={"thread_priority": 20})
    assert len(commands(params, "none")) == len(NODES)  # apart, each keeps its own value
    for compose in ("pairs", "all"):
        with pytest.raises(RunError) as info:
            commands(params, compose)
        text = str(info.value)
        assert "plant+ccd_sensor" in text and "disagree on thread_priority" in text
        assert "10" in text and "20" in text and "run them apart" in text
    # The estimator and the controller only meet in their own pair.
    params = _hand_params(controller={"preset": "rig"})
    out = commands(params, "none")
    assert "preset:=rig" in out[3][1]
    with pytest.raises(RunError, match=r"disturbance_estimator\+controller.*preset"):
        commands(params, "pairs")
    with pytest.raises(RunError, match="preset"):
        commands(params, "all")


def test_commands_merge_the_parameters_of_a_group() -> None:
    params = _hand_params(plant={"duration": 1.5}, controller={"stale_timeout": 3.0})
    out = commands(params, "pairs")
    assert [name for name, _argv in out] == [
        "plant+ccd_sensor",
        "disturbance_estimator+controller",
        "balance",
    ]
    (_n0, a0), (_n1, a1), _balance = out
    assert a0[1:4] == ["--nodes", "plant,ccd_sensor", "--ros-args"]
    assert _params(a0) == {
        "preset": "paper-sim",
        "lockstep": "true",
        "thread_priority": "10",
        "duration": "1.5",
    }
    assert _params(a1) == {
        "preset": "paper-sim",
        "lockstep": "true",
        "thread_priority": "10",
        "stale_timeout": "3.0",
    }
    (name, argv), _balance = commands(params, "all")
    assert name == LOOP and argv[2] == "plant,ccd_sensor,disturbance_estimator,controller"
    assert _params(argv)["duration"] == "1.5" and _params(argv)["stale_timeout"] == "3.0"


# ------------------------------------------------------ lockstep: every layout = sim

DURATION = 1.5  # the swing is measured over t >= 1 s
LOCKSTEP = (
    "--lockstep",
    "--scenario",
    "square",
    "--controller",
    "dfcf",
    "--duration",
    str(DURATION),
    "--seed",
    "7",
)
METRICS = (
    "swing_mm",
    "max_dev_mm",
    "rms_dev_mm",
    "estimate_error_rms_N",
    "voltage_rms_V",
    "small_signal_stable",
    "x_min_m",
    "x_max_m",
    "steps",
    "complete",
    "held_in_gap",
)


@pytest.fixture(scope="module")
def lockstep_runs(
    tmp_path_factory: pytest.TempPathFactory, ros_domain_id: int
) -> dict[str, dict[str, Any]]:
    out = {}
    for compose in LAYOUTS:
        cwd = tmp_path_factory.mktemp(f"lockstep-{compose}")
        t0 = time.monotonic()
        out[compose] = msbs_run_json(cwd, ros_domain_id, *LOCKSTEP, "--compose", compose)
        print(
            f"lockstep --compose {compose}: {time.monotonic() - t0:.1f} s wall, "
            f"{out[compose]['steps_per_s']:.0f} steps/s"
        )
    return out


@pytest.fixture(scope="module")
def sim_metrics(tmp_path_factory: pytest.TempPathFactory, ros_domain_id: int) -> dict[str, Any]:
    proc = msbs(
        tmp_path_factory.mktemp("sim"),
        ros_domain_id,
        "sim",
        "--json",
        "--scenario",
        "square",
        "--controller",
        "dfcf",
        "--duration",
        str(DURATION),
        "--seed",
        "7",
    )
    assert proc.returncode == 0, proc.stderr
    m = json.loads(proc.stdout)
    ref = simulate(
        settings("paper-sim", "square", "dfcf", {"sensor_seed": 7, "disturbance_seed": 7}), DURATION
    ).metrics()
    assert m["swing_mm"] == ref["swing_mm"]  # msbs sim is simulate()
    return m


@pytest.mark.slow
@pytest.mark.parametrize("compose", list(LAYOUTS))
def test_lockstep_equals_the_simulator_in_every_layout(
    lockstep_runs: dict[str, dict[str, Any]], sim_metrics: dict[str, Any], compose: str
) -> None:
    s = lockstep_runs[compose]
    n = round(DURATION / 0.0005)
    assert s["compose"] == compose and s["mode"] == "lockstep" and s["failure"] is None
    assert s["complete"] and s["steps"] == n and s["held_in_gap"]
    assert len(s["exit_codes"]) == len(LAYOUTS[compose])
    assert set(s["exit_codes"]) == {"+".join(g) for g in LAYOUTS[compose]}
    assert unclean_exits(s) == {}, s["exit_codes"]
    assert s["swing_mm"] is not None and s["swing_mm"] > 0
    for k in ("swing_mm", "max_dev_mm", "rms_dev_mm", "estimate_error_rms_N"):
        assert s[k] == pytest.approx(sim_metrics[k], rel=1e-12, abs=0.0), k
    # The runner sees period k's voltage in state k+1 and not the last period's (no state
    # follows it; the effort holds the one before): the simulator's to 1.1e-3 at worst
    # (the chatter of a 1.5 s run); test_graph_bags checks the bag's effort exactly.
    for k in ("voltage_rms_V", "voltage_rms_above_50Hz_V", "saturated_fraction"):
        assert s[k] == pytest.approx(sim_metrics[k], rel=1e-2, abs=1e-3), k
    for k in ("small_signal_stable", "held_in_gap"):
        assert s[k] == sim_metrics[k], k
    # The nodes' diagnostics as the runner saw them: every node's, since the runner's
    # monitor subscribes to the state (which the plant waits for) only once it has matched
    # every node's /diagnostics writer, and each node waits at shutdown for its last
    # report to be acknowledged.
    nodes = s["nodes"]
    assert set(nodes) == set(NODE_NAMES), nodes
    assert nodes["plant"]["lockstep_timeouts"] == "0"
    assert nodes["plant"]["loop_samples"] == "0"  # lockstep measures no loop latency
    sent = {
        "plant": "/msbs/plant/state",
        "ccd_sensor": "/msbs/ccd/position",
        "controller": "/msbs/controller/command",
        "disturbance_estimator": "/msbs/estimator/disturbance",
    }
    for name, kv in nodes.items():
        assert kv["scheduling"] == "other", (name, kv)
        if name in sent:
            assert int(kv["sent:" + sent[name]]) == n, (name, kv)
    # The balance reads from the first estimate it is matched with (never gating the
    # loop): at most one reading per 10 samples once its 369-sample span is full.
    assert 0 <= int(nodes["balance"]["sent:/msbs/balance/wrench"]) <= (n - 369) // 10 + 1
    assert nodes["controller"]["sample_to_command_samples"] == "0"


@pytest.mark.slow
@pytest.mark.parametrize("compose", ["pairs", "all"])
def test_composed_lockstep_equals_separate_processes_exactly(
    lockstep_runs: dict[str, dict[str, Any]], compose: str
) -> None:
    apart, composed = lockstep_runs["none"], lockstep_runs[compose]
    assert {k: composed[k] for k in METRICS} == {k: apart[k] for k in METRICS}


# ----------------------------------------------------- real time, composed, SCHED_FIFO

_PR_CAPBSET_DROP, _CAP_IPC_LOCK, _CAP_SYS_NICE = 24, 14, 23


def _without_real_time_rights() -> None:
    """preexec_fn: the run and every node it starts lose CAP_SYS_NICE and CAP_IPC_LOCK
    (even as root: dropped from the bounding set, so no exec gets them back) and have
    no rtprio or memlock limit: what a laptop user has."""
    import ctypes
    import resource

    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    for cap in (_CAP_IPC_LOCK, _CAP_SYS_NICE):
        libc.prctl(_PR_CAPBSET_DROP, cap, 0, 0, 0)  # EPERM unprivileged: nothing to drop
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    resource.setrlimit(resource.RLIMIT_MEMLOCK, (0, 0))


@pytest.mark.slow
@pytest.mark.parametrize("rights", ["as given", "none"])
def test_real_time_composed_loop_under_fifo_reports_its_latency(
    tmp_path: Path, ros_domain_id: int, rights: str
) -> None:
    duration = 1.0
    # PID: it tolerates a command a period late best (docs/graph.md), so the rod stays
    # in the gap on a loaded machine even with normal scheduling.
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "msbs_bringup.cli",
            "run",
            "--json",
            "--quiet",
            "--compose",
            "all",
            "--controller",
            "pid",
            "--duration",
            str(duration),
            "--set",
            "thread_priority=10",
            "--set",
            "lock_memory=true",
            # Not a timing test: without the rights the loop runs late, which is the
            # run's verdict (msbs_report.verdict), not what this test checks.
            "--late-limit",
            "100",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        env=env_for(ros_domain_id),
        preexec_fn=_without_real_time_rights if rights == "none" else None,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads(proc.stdout)
    n = round(duration / 0.0005)
    assert s["mode"] == "real time" and s["compose"] == "all" and s["failure"] is None
    assert set(s["exit_codes"]) == {LOOP, "balance"} and unclean_exits(s) == {}
    nodes = s["nodes"]
    assert set(nodes) == set(NODE_NAMES)
    plant, ctl = nodes["plant"], nodes["controller"]
    print(
        f"real time, --compose all, thread_priority 10, rights {rights}: scheduling "
        f"{plant['scheduling']!r}, loop p50 {plant['loop_p50_us']} us p99 "
        f"{plant['loop_p99_us']} us max {plant['loop_max_us']} us ({plant['loop_samples']}"
        f" samples), sample->command p50 {ctl['sample_to_command_p50_us']} us, late "
        f"{plant['late_commands']}"
    )
    # It ran to the end (the monitor may lose a burst of states on a loaded machine).
    assert s["steps"] >= 0.95 * n and 0 < int(plant["sent:/msbs/plant/state"]) <= n
    assert s["held_in_gap"]
    log = (tmp_path / "log" / "msbs-run" / f"{LOOP}.log").read_text()
    # One process: the same scheduling for every node, fifo 10 or (refused) other with
    # the reason in the log, once for the process.
    sched = {v["scheduling"] for k, v in nodes.items() if k != "balance"}
    assert len(sched) == 1, sched
    assert nodes["balance"]["scheduling"] == "other"  # never the loop's priority
    if rights == "none":
        assert sched == {"other"}
    if sched == {"fifo 10"}:
        assert "refused" not in log
    else:
        assert sched == {"other"}
        assert log.count("SCHED_FIFO priority 10 refused") == 1, log
        assert "running with normal scheduling" in log
        assert log.count("mlockall refused") == 1, log
    for prefix, node in (("loop", plant), ("sample_to_command", ctl)):
        samples = int(node[f"{prefix}_samples"])
        p50, p99, mx = (float(node[f"{prefix}_{q}_us"]) for q in ("p50", "p99", "max"))
        assert 0 < samples <= n, node
        assert 0.0 < p50 <= p99 <= mx, node  # bin edges, capped at the exact max


# In-process delivery (msbs_graph.local_bus) in the loop container: when it is on.
def test_loop_container_delivers_in_process_unless_told_or_bridged() -> None:
    from msbs_bringup.container import BRIDGE_MEMBER, LOCAL_DELIVERY_ENV, local_delivery

    loop = ["plant", "ccd_sensor", "disturbance_estimator", "controller"]
    assert local_delivery(loop, {})
    assert local_delivery(loop, {LOCAL_DELIVERY_ENV: "1"})
    assert not local_delivery(loop, {LOCAL_DELIVERY_ENV: "0"})
    assert not local_delivery(["plant"], {})  # one member: nothing to hand over
    assert not local_delivery([BRIDGE_MEMBER, "controller"], {})  # publishes from a thread
