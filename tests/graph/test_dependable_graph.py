"""The graph under reordering, loss, restarts and a stalled recorder (issue 11).

In one process: inputs of different topics delivered out of order to the estimator, a
lost estimate 0 and a lost command at start-up, the start gate waiting for a recorder.
Across processes (`msbs run`): a killed estimator or controller restarted by --respawn
rejoins, and a recorder that stalls past the publishers' history makes the run say how
much it lost, where, and exit 1.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from conftest import child_processes, udp_ports
from test_nodes import Graph, executor, make_graph  # noqa: F401 - fixtures

import msbs_graph as graph
from msbs import topics
from msbs.estimation.estimators import EstimatorSettings, make_estimator
from msbs.loop.simulator import settings, simulate
from msbs_controller.controller_node import ControllerNode
from msbs_estimator.estimator_node import EstimatorNode
from msbs_graph import middleware
from msbs_interfaces.msg import CoilCurrent, DisturbanceEstimate, PositionMeasurement
from msbs_plant.plant_node import PlantNode

# ------------------------------------------------------------------ pure start gate


def _ready(**extra: dict[str, int]) -> dict[str, dict[str, int]]:
    reports: dict[str, dict[str, int]] = {}
    for topic, writer, reader in topics.LOOP_LINKS:
        reports.setdefault(writer, {})["out:" + topic] = (
            reports.get(writer, {}).get("out:" + topic, 0) + 1
        )
        reports.setdefault(reader, {})["in:" + topic] = 1
    reports.update(extra)
    return reports


def test_the_start_gate_needs_every_link_and_every_monitor_input() -> None:
    assert topics.missing_links(_ready()) == []
    no_est = _ready()
    no_est["controller"]["in:" + topics.ESTIMATE] = 0  # the graph shows it, not matched
    assert topics.missing_links(no_est) == [f"{topics.ESTIMATE} -> controller"]
    # A recorder that will read the state but has not matched it yet, and whose reader
    # the plant's writer has not matched either.
    rec = {"in:" + topics.STATE: 0}
    missing = topics.missing_links(_ready(recorder=rec), ["recorder"])
    assert f"{topics.STATE} -> recorder" in missing
    assert f"{topics.STATE}: plant matched 1 of 2 readers" in missing
    assert topics.missing_links(_ready(), ["recorder"]) == ["recorder (no readiness report yet)"]
    both = _ready(recorder={"in:" + topics.STATE: 1})
    both["plant"]["out:" + topics.STATE] = 2
    assert topics.missing_links(both, ["recorder"]) == []


def test_recorder_lag_is_the_slowest_monitor_on_the_plant_state() -> None:
    reports = {
        "recorder": {
            "in:" + topics.STATE: 1,
            "taken:" + topics.STATE: 900,
            "in:" + topics.COMMAND: 1,
            "taken:" + topics.COMMAND: 400,
        },
        "msbs_run_monitor": {"in:" + topics.STATE: 1, "taken:" + topics.STATE: 700},
    }
    # The state count is what `sent` counts; the command count drifts from it (a
    # restarted controller's lost outputs) and must not make the plant wait for ever.
    assert topics.recorder_lag(1000, reports, ["recorder"]) == 100
    assert topics.recorder_lag(1000, reports, ["recorder", "msbs_run_monitor"]) == 300
    # A monitor that does not read the state: its slowest loop topic.
    no_state = {"rec": {"in:" + topics.COMMAND: 1, "taken:" + topics.COMMAND: 400}}
    assert topics.recorder_lag(1000, no_state, ["rec"]) == 600
    assert topics.recorder_lag(1000, {}, ["recorder"]) == 0


# ------------------------------------------------------------------ in one process


def test_estimator_computes_every_sample_whatever_the_arrival_order(
    ros_context: Any, make_node: Callable[..., Any], spin_until: Any, ros_executor: Any
) -> None:
    """Position k+1 before current k (today: sample k never estimated, and deadlock)."""
    values = settings("paper-sim", "square", "dfcf")
    est = EstimatorNode(
        context=ros_context,
        parameter_overrides=graph.overrides({"lockstep": True, "preset": "paper-sim"}),
    )
    ros_executor.add_node(est)
    try:
        node = make_node("feeder")
        qos = graph.input_qos(True)
        pos = node.create_publisher(PositionMeasurement, topics.POSITION, qos)
        cur = node.create_publisher(CoilCurrent, topics.CURRENT, qos)
        got: dict[int, float] = {}
        sub = node.create_subscription(
            DisturbanceEstimate,
            topics.ESTIMATE,
            lambda m: got.setdefault(m.sample_index, m.disturbance_estimate),
            qos,
        )
        # Matched at both ends of every link (a writer alone matching is not enough).
        assert spin_until(
            lambda: (
                pos.get_subscription_count()
                and cur.get_subscription_count()
                and est.out.pub.get_subscription_count()
                and sub.get_publisher_count()
                and all(m() for _t, m in est.inputs.matched)
            ),
            20.0,
        )
        ys = [0.12 + 1e-5 * k for k in range(4)]
        currents = [0.5 + 0.01 * k for k in range(4)]
        # Any order a lockstep graph can produce (position k+1 before current k; step 2
        # only after estimate 0, which command 1 needs), with duplicates.
        order = [
            ("y", 0),
            ("y", 1),
            ("i", 1),
            ("i", 0),
            ("y", 2),
            ("i", 3),
            ("y", 3),
            ("i", 2),
            ("i", 2),
            ("y", 1),
        ]
        offered = []
        offer = est.seq.offer
        est.seq.offer = lambda *a: offered.append(a[:2]) or offer(*a)  # type: ignore[method-assign]
        for kind, k in order:
            if kind == "y":
                pos.publish(PositionMeasurement(sample_index=k, position=ys[k], valid=True))
            else:
                cur.publish(CoilCurrent(sample_index=k, current=currents[k], valid=True))
            n = len(offered)  # each arrives before the next is sent: the order is ours
            assert spin_until(lambda n=n: len(offered) > n, 20.0)
        assert offered == [("position" if kind == "y" else "current", k) for kind, k in order]
        assert spin_until(lambda: len(got) == 4, 20.0), got
        ref = make_estimator(EstimatorSettings.from_values(values))
        assert [got[k] for k in range(4)] == [ref.update(ys[k], currents[k]) for k in range(4)]
        assert est.seq.counts["duplicates"] + est.seq.counts["republished"] >= 2
    finally:
        ros_executor.remove_node(est)
        est.destroy_node()


def _dropping(
    cls: type, channel: str, drop: set[int], monkeypatch: pytest.MonkeyPatch, dropped: list[int]
) -> None:
    """Make `cls` lose the messages of `channel` with these sample indices, once each:
    its input on that topic drops them before anything else sees them."""
    topic = {
        "estimate": topics.ESTIMATE,
        "position": topics.POSITION,
        "current": topics.CURRENT,
        "command": topics.COMMAND,
    }[channel]
    inlet = graph.LoopNode.inlet

    def lossy_inlet(self: Any, msg_type: type, t: str, callback: Any) -> Any:
        if t != topic:
            return inlet(self, msg_type, t, callback)

        def lossy(msg: Any) -> None:
            if msg.sample_index in drop:
                drop.discard(msg.sample_index)
                dropped.append(msg.sample_index)
                return
            callback(msg)

        return inlet(self, msg_type, t, lossy)

    monkeypatch.setattr(cls, "inlet", lossy_inlet)


@pytest.mark.parametrize(
    ("cls", "channel", "indices"),
    [
        (ControllerNode, "estimate", {0, 700}),  # estimate 0 at start-up: deadlock on main
        (ControllerNode, "position", {0, 333}),
        (ControllerNode, "current", {1}),
        (PlantNode, "command", {0, 500}),
    ],
)
def test_a_lost_message_is_recovered_and_the_run_equals_the_simulator(
    make_graph: Callable[..., Graph],  # noqa: F811
    monkeypatch: pytest.MonkeyPatch,
    cls: type,
    channel: str,
    indices: set[int],
) -> None:
    dropped: list[int] = []
    _dropping(cls, channel, set(indices), monkeypatch, dropped)
    values = settings("paper-sim", "square", "dfcf")
    duration = 0.5
    n = round(duration / 0.0005)
    g = make_graph(values, lockstep=True, duration=duration, lockstep_timeout=0.2)
    g.run_to(n - 1)
    assert g.spin_until(lambda: len(g.monitor.f_hat) >= n, 30.0)
    sim = simulate(values, duration)
    assert sorted(dropped) == sorted(indices)
    assert g.x() == sim.x
    assert [g.monitor.f_hat[k] for k in range(n)] == sim.f_hat
    assert g.nodes["plant"].stepper.resends >= len(indices)


def test_the_plant_waits_for_an_awaited_recorder(
    ros_context: Any,
    executor: Any,  # noqa: F811
    tmp_path: Path,
) -> None:
    """wait_for names a recorder: step 0 waits until it has matched every loop topic, so
    the bag holds step 0 of every topic (today: no estimates before step 2)."""
    import msbs_bag as bag
    from msbs_bringup.node_params import node_parameters
    from msbs_bringup.node_registry import node_classes
    from msbs_bringup.recorder_node import Recorder

    values = settings("paper-sim", "square", "dfcf")
    # lockstep_timeout 60: a step stalled past the default 0.5 s on a loaded machine is
    # resent (a documented duplicate), and this test counts every step exactly once.
    params = node_parameters(
        values,
        {"lockstep": True, "duration": 0.05, "wait_for": "recorder", "lockstep_timeout": 60.0},
    )
    nodes = {
        name: cls(context=ros_context, parameter_overrides=graph.overrides(params[name]))
        for name, cls in node_classes().items()
    }
    for n in nodes.values():
        executor.add_node(n)
    plant = nodes["plant"]
    rec = None
    try:
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
        assert not plant.running
        assert any("recorder" in m for m in plant._loop_missing())
        path = tmp_path / "bag"
        from rclpy.parameter import Parameter

        rec = Recorder(
            context=ros_context,
            parameter_overrides=[
                Parameter("output", value=str(path)),
                Parameter("discovery_period", value=0.1),
                Parameter("use_sim_time", value=True),
            ],
        )
        # Its own SingleThreadedExecutor, as its main() runs it: it polls its readers
        # (the EventsExecutor would dispatch them).
        from rclpy.executors import SingleThreadedExecutor

        rex = SingleThreadedExecutor(context=ros_context)
        rex.add_node(rec)

        def spin() -> None:
            executor.spin_once(timeout_sec=0.01)
            rex.spin_once(timeout_sec=0.01)

        deadline = time.monotonic() + 60.0
        while not plant.complete and time.monotonic() < deadline:
            spin()
        assert plant.complete
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and any(
            rec.counts.get(t, 0) < 100 for t in topics.LOOP_TOPICS
        ):
            spin()
        rec.stop()
        rex.remove_node(rec)
        rex.shutdown()
        series = bag.read_series(path, topics=list(topics.LOOP_TOPICS))
        for topic in topics.LOOP_TOPICS:
            idx = series[topic]["step" if topic == topics.STATE else "sample_index"]
            assert sorted(idx) == list(range(100)), topic
    finally:
        if rec is not None:
            rec.destroy_node()
        for n in nodes.values():
            executor.remove_node(n)
            n.destroy_node()


# ------------------------------------------------------------------ across processes


def _children(pid: int) -> dict[int, str]:
    return child_processes(pid)


def _wait_for(predicate: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _start_run(cwd: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "msbs_bringup.cli", "run", "--json", "--quiet", *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def _finish(proc: subprocess.Popen[str], timeout: float = 600.0) -> tuple[int, dict, str]:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        raise AssertionError(f"msbs run did not finish within {timeout} s: {err[-2000:]}") from None
    return proc.returncode, json.loads(out) if out.strip() else {}, err


def _started(cwd: Path) -> bool:
    log = cwd / "log" / "msbs-run" / "plant.log"
    return log.exists() and "starting at step 0" in log.read_text()


@pytest.mark.slow
@pytest.mark.parametrize("node", ["disturbance_estimator", "controller"])
def test_a_killed_node_restarts_rejoins_and_the_run_completes(tmp_path: Path, node: str) -> None:
    proc = _start_run(
        tmp_path,
        "--lockstep",
        "--respawn",
        "--scenario",
        "square",
        "--controller",
        "dfcf",
        "--duration",
        "4",
    )
    try:
        _wait_for(lambda: _started(tmp_path), 120.0, "the plant's step 0")
        # Mid-run, not at steps 0-1 (a node killed there starts again at step 0): the run
        # takes 4 s of sim time, 3-15 s of wall time here.
        started = time.monotonic()
        _wait_for(lambda: time.monotonic() - started > 1.0, 5.0, "1 s into the run")
        name = node if node != "controller" else "dfcf_controller"
        victim = [pid for pid, cmd in _children(proc.pid).items() if f"/{name} " in cmd]
        assert len(victim) == 1, _children(proc.pid)
        os.kill(victim[0], signal.SIGKILL)
        # Seen from outside: the process started again holds the ports of participant id
        # FIRST_RESPAWN_ID (RTPS metatraffic unicast 7400 + 250 x domain + 10 + 2 x id), not
        # the dead one's, whose shared-memory port other writers may keep (middleware).
        port = 7400 + 250 * int(os.environ["ROS_DOMAIN_ID"]) + 10 + 2 * middleware.FIRST_RESPAWN_ID
        _wait_for(
            lambda: any(
                port in udp_ports(pid)
                for pid, cmd in _children(proc.pid).items()
                if pid != victim[0] and f"/{name} " in cmd
            ),
            120.0,
            f"the restarted {name} on UDP port {port}",
        )
    finally:
        code, s, err = _finish(proc)
    assert code == 0, err[-6000:] + _log_tails(tmp_path)  # where each node was
    assert f"(restart 1, DDS participant id {middleware.FIRST_RESPAWN_ID})" in err, err[-3000:]
    # One restart; a second only if the first one did not bring the loop back within
    # run_graph.REJOIN_TIMEOUT_S (said on stderr, its stacks in its log).
    again = "has not brought the loop back" in err
    assert s["restarts"] == {node: 2 if again else 1}, err[-6000:]
    assert node in s["rejoined_at_step"] and s["rejoined_at_step"][node] > 0
    assert "rejoined" in s["note"]
    assert s["steps"] == 8000 and s["complete"] and s["held_in_gap"]


def _log_tails(cwd: Path, lines: int = 15) -> str:
    """The last lines of every node's log of a run in `cwd`, for a failure's message."""
    out = []
    for log in sorted((cwd / "log" / "msbs-run").glob("*.log")):
        out.append(f"\n== {log.name}:\n" + "\n".join(log.read_text().splitlines()[-lines:]))
    return "".join(out)


def _plant_done(cwd: Path) -> bool:
    log = cwd / "log" / "msbs-run" / "plant.log"
    return log.exists() and "run complete" in log.read_text()


@pytest.mark.slow
def test_a_stalled_recorder_loses_data_loudly(tmp_path: Path) -> None:
    """Real time: a recorder stopped from step 0 until the plant has run 15 s (30000
    steps) falls out of the publishers' history (PUBLISH_DEPTH, 20000) and its own
    queue (5000); the run says what it lost per topic, stores it with the bag, and
    exits 1. (Stopped for as many steps, not seconds: a loaded machine steps slower.)"""
    path = tmp_path / "bag"
    assert 15.0 * 2000 > graph.PUBLISH_DEPTH + 5000
    proc = _start_run(
        tmp_path,
        "--scenario",
        "square",
        "--controller",
        "pid",
        "--duration",
        "15",
        "--bag",
        str(path),
        "--compose",  # the plant's own log (plant.log) says when it is done
        "none",
        # Normal scheduling, as this case was measured: under SCHED_FIFO with the recorder
        # stopped, a loaded full suite's loop crawled (98.6 % of commands late) and the
        # 15 s never filled the history, so nothing was lost to report.
        "--set",
        "thread_priority=0",
        "--set",
        "cpu_dma_latency=-1",
    )
    try:
        _wait_for(lambda: _started(tmp_path), 120.0, "the plant's step 0")
        rec = [pid for pid, cmd in _children(proc.pid).items() if "/recorder " in cmd]
        assert len(rec) == 1
        os.kill(rec[0], signal.SIGSTOP)
        try:
            _wait_for(lambda: _plant_done(tmp_path), 600.0, "the plant's last step")
        finally:
            os.kill(rec[0], signal.SIGCONT)
    finally:
        code, s, err = _finish(proc)
    assert code == 1, err[-3000:]
    lost = s["recording"]["lost"]
    assert lost and all(n > 0 for n in lost.values())
    assert "the bag lost messages" in err
    stored = json.loads((path / "msbs-recording.json").read_text())
    assert stored["lost"] == lost
    for topic, n in lost.items():
        assert stored["recorded"][topic] + n == stored["sent"][topic]


def test_the_bridge_gate_has_no_ccd_and_answers_for_the_positions() -> None:
    """The hardware bridge stands in for plant and CCD: its gate (shared StartGate code)
    checks the rig-side links without the state -> CCD one."""
    links = topics.BRIDGE_LINKS
    assert all(t != topics.STATE for t, _w, _r in links)
    assert (topics.POSITION, "plant", "controller") in links
    reports: dict[str, dict[str, int]] = {}
    for topic, writer, reader in links:
        reports.setdefault(writer, {})["out:" + topic] = (
            reports.get(writer, {}).get("out:" + topic, 0) + 1
        )
        reports.setdefault(reader, {})["in:" + topic] = 1
    assert topics.missing_links(reports, (), links) == []
    assert topics.missing_links(reports, ["recorder"], links) == [
        "recorder (no readiness report yet)"
    ]


def test_a_recorder_of_every_topic_waits_for_the_balance_and_clock() -> None:
    """A recorder of every /msbs topic (in:* = 1) must have matched the other /msbs
    outputs of the reporting nodes (the balance's wrench: the demo lost its first 21
    readings), and /clock when it lists it (sim time)."""
    wrench = "/msbs/balance/wrench"
    rec = {"in:*": 1, **{"in:" + t: 1 for t in topics.LOOP_TOPICS}, "in:" + topics.CLOCK: 0}
    reports = _ready(recorder=rec, balance={"out:" + wrench: 0, "in:" + topics.ESTIMATE: 1})
    for topic, _w, _r in topics.LOOP_LINKS:
        reports[
            "plant"
            if topic in (topics.STATE, topics.CURRENT)
            else {
                topics.POSITION: "ccd_sensor",
                topics.ESTIMATE: "disturbance_estimator",
                topics.COMMAND: "controller",
            }[topic]
        ]["out:" + topic] += 1
    reports["disturbance_estimator"]["out:" + topics.ESTIMATE] += 1  # the balance too
    reports["plant"]["out:" + topics.CLOCK] = 1
    missing = topics.missing_links(reports, ["recorder", "balance"])
    assert missing == [
        f"{topics.CLOCK} -> recorder",
        f"{wrench} -> recorder",
        f"{wrench}: balance matched 0 of 1 readers",
    ]
    reports["recorder"]["in:" + wrench] = 1
    reports["recorder"]["in:" + topics.CLOCK] = 1
    reports["balance"]["out:" + wrench] = 1
    assert topics.missing_links(reports, ["recorder", "balance"]) == []
