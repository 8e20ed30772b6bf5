"""msbs estop | rearm | status | param against a running graph (msbs_bringup.operator_cmd)."""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from host_witness import retried_on_host_stall

from msbs.params import ParamError
from msbs_bringup import operator_cmd
from msbs_graph.readiness import service_servers


def msbs(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "msbs_bringup.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_values_are_checked_against_the_nodes_specs() -> None:
    assert operator_cmd.parse_value("controller", "k_p", "120") == 120.0
    assert operator_cmd.parse_value("plant", "disturbance", "step") == "step"
    with pytest.raises(ParamError, match="did you mean k_p"):
        operator_cmd.parse_value("controller", "k_pp", "1")
    with pytest.raises(ParamError, match="not a number"):
        operator_cmd.parse_value("controller", "k_p", "abc")
    with pytest.raises(ParamError, match="no msbs node 'controler'.*did you mean controller"):
        operator_cmd.parse_value("controler", "k_p", "1")


def test_bad_arguments_exit_2_before_joining_any_graph() -> None:
    assert msbs("param", "set", "controller", "k_pp", "1").returncode == 2
    assert msbs("param", "set", "controller", "k_p").returncode == 2


def test_nothing_running_is_said_and_exits_1() -> None:
    r = msbs("rearm", "--domain", "231", "--wait", "1")
    assert r.returncode == 1 and "/plant/rearm was not found within 1 s" in r.stderr, r.stderr


def test_an_estop_whose_answer_is_lost_is_sent_again_a_rearm_never(
    ros_context: Any, ros_domain_id: int, capsys: pytest.CaptureFixture[str]
) -> None:
    """Fast DDS drops a service's answer when the service has not matched the client's
    reply reader 100 ms after it took the request (rmw_fastrtps issue 842): the e-stop is
    latched and the operator is told nothing answered. Made here by services that take
    their first request and never answer it: the e-stop is sent again after RESEND_S and
    the answer to a copy taken; the re-arm is sent once (a late copy could clear a latch
    set since), and the operator told that it may have been served, or, once the plant's
    latch (here the 6-DOF graph's topic) says armed after it, that it was done."""
    from rclpy.node import Node
    from std_srvs.srv import Trigger

    from msbs_graph.safety import SIXDOF_SAFETY, safety_qos
    from msbs_interfaces.msg import SafetyState

    node = Node("plant", context=ros_context)
    latch = node.create_publisher(SafetyState, SIXDOF_SAFETY, safety_qos())
    says_armed = threading.Event()  # the plant publishes its latch once it re-armed
    armed: list[float] = []  # when the fake plant's latch said armed
    published = [0]
    services = {
        name: node.create_service(Trigger, f"/plant/{name}", lambda req, res: res)
        for name in ("estop", "rearm")
    }
    taken: dict[str, list[float]] = {name: [] for name in services}
    stop = threading.Event()

    def serve() -> None:  # by hand, not by an executor: each first answer is never sent
        while not stop.is_set():
            idle = True
            for name, srv in services.items():
                with srv.handle:
                    got = srv.handle.service_take_request(Trigger.Request)
                if got is None or got[1] is None:
                    continue
                idle = False
                taken[name].append(time.monotonic())
                if name == "rearm" and says_armed.is_set():
                    # Served, the answer lost: the plant's latch says armed from now on,
                    # and repeats (one message alone could be stored history).
                    armed.append(time.monotonic())
                elif name == "estop" and len(taken[name]) > 1:
                    answer = Trigger.Response(success=True, message=f"{name} answered")
                    srv.send_response(answer, got[1])
            if armed and time.monotonic() - armed[-1] >= 0.2:  # a running plant's repeat
                armed.append(time.monotonic())
            if armed and len(armed) > published[0]:
                latch.publish(SafetyState(estopped=False))
                published[0] = len(armed)
            if idle:
                time.sleep(0.001)  # nothing came: poll again

    server = threading.Thread(target=serve, daemon=True)
    server.start()
    try:
        session = operator_cmd._Session(ros_domain_id)
        try:
            estop = session.call(Trigger, "/plant/estop", Trigger.Request(), 60.0, resend=True)
            estop_sent = session.sent
            # One latch message, stored (TRANSIENT_LOCAL) and never repeated: a plant's last
            # word, not a running plant's, so it does not judge the re-arm.
            latch.publish(SafetyState(estopped=False))
            unjudged = operator_cmd._trigger(session, "/plant/rearm", 3.0, False)
            rearm_sent = session.sent
            said = capsys.readouterr().err
            says_armed.set()
            by_latch = operator_cmd._trigger(session, "/plant/rearm", 3.0, False)
        finally:
            session.close()
    finally:
        stop.set()
        server.join(10.0)
        node.destroy_node()
    assert estop is not None and estop.message == "estop answered", (estop, taken)
    assert estop_sent >= 2 and len(taken["estop"]) >= 2, (estop_sent, taken)
    assert unjudged == 1 and session.found and rearm_sent == 1, (unjudged, rearm_sent)
    assert "may have been served with its answer lost" in said, said
    assert by_latch == 0 and len(taken["rearm"]) == 2, (by_latch, taken)  # one request each
    out = capsys.readouterr()
    assert "/plant/rearm: done: the plant is armed" in out.out, out
    assert f"{SIXDOF_SAFETY} says the plant is armed" in out.err, out


def test_an_estop_reaches_a_plant_that_the_graph_never_calls_ready(
    ros_context: Any, ros_domain_id: int, capsys: pytest.CaptureFixture[str]
) -> None:
    """rmw_fastrtps calls a service ready only when the graph lists as many request readers
    as reply writers under its name and the client matched as many of each. Any half-listed
    server in the domain (a process killed in its teardown, listed until its lease ends)
    keeps a live plant "not ready". Made here by a second server of /plant/estop and
    /plant/rearm with a best-effort reply writer, which no client can match: the plant's own
    services answer every request all along. The e-stop is sent anyway and answered; the
    re-arm is never sent (it must not go twice), and the operator is told why."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_srvs.srv import Trigger

    plant = Node("plant", context=ros_context)
    served: dict[str, int] = {"estop": 0, "rearm": 0}

    def server(name: str) -> Callable[[Any, Any], Any]:
        def serve(request: Any, response: Any) -> Any:
            served[name] += 1
            return Trigger.Response(success=True, message=f"{name}: the plant's answer")

        return serve

    for name in served:
        plant.create_service(Trigger, f"/plant/{name}", server(name))
    other = Node("other_server", context=ros_context)
    best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    for name in served:
        other.create_service(Trigger, f"/plant/{name}", lambda q, r: r, qos_profile=best_effort)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(plant)  # the other server is never spun: listed, and silent
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.02)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    try:
        session = operator_cmd._Session(ros_domain_id)
        try:
            probe = session.node.create_client(Trigger, "/plant/estop")
            halves = functools.partial(service_servers, session.node, "/plant/estop")
            both = session.spin_until(lambda: [len(h) for h in halves()] == [2, 2], 30.0)
            assert both, halves()
            session.spin_until(probe.service_is_ready, 3.0)
            assert not probe.service_is_ready()  # what this test makes: never ready
            estop = session.call(Trigger, "/plant/estop", Trigger.Request(), 30.0, resend=True)
            estop_found = session.found
            rearm = operator_cmd._trigger(session, "/plant/rearm", 3.0, False)
        finally:
            session.close()
    finally:
        stop.set()
        spinner.join(10.0)
        executor.shutdown()
        other.destroy_node()
        plant.destroy_node()
    assert estop is not None and estop.message == "estop: the plant's answer", (estop, served)
    assert estop_found and served["estop"] >= 1, served
    said = capsys.readouterr().err
    assert rearm == 1 and served["rearm"] == 0, (rearm, served)
    assert "/plant/rearm is listed" in said and "so nothing was sent" in said, said
    assert "2 request reader(s) and 2 reply writer(s)" in said, said


def test_status_prints_the_6dof_plants_latch(
    ros_context: Any, ros_domain_id: int, capsys: pytest.CaptureFixture[str]
) -> None:
    """`msbs status` against a 6-DOF graph: its plant's latch is on /msbs/sixdof/safety
    (the one-axis graph's on /msbs/safety, which status read alone): both are printed."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.node import Node

    from msbs_graph.qos import diagnostics_qos
    from msbs_graph.safety import SIXDOF_SAFETY, safety_qos
    from msbs_interfaces.msg import SafetyState

    node = Node("plant", context=ros_context)
    diag = node.create_publisher(DiagnosticArray, "/diagnostics", diagnostics_qos())
    latch = node.create_publisher(SafetyState, SIXDOF_SAFETY, safety_qos())
    report = DiagnosticStatus(name="plant", hardware_id="msbs", message="6-DOF, stepping")
    diag.publish(DiagnosticArray(status=[report]))  # TRANSIENT_LOCAL: kept for a late reader
    latch.publish(SafetyState(estopped=True, reason="~/estop service"))
    try:
        session = operator_cmd._Session(ros_domain_id)
        try:
            code = operator_cmd._status(session, 30.0)
        finally:
            session.close()
    finally:
        node.destroy_node()
    out = capsys.readouterr().out
    assert code == 0 and "plant: OK    6-DOF, stepping" in out, out
    assert "6-DOF plant latch: e-stopped (~/estop service)" in out, out


@pytest.mark.slow
@retried_on_host_stall()
def test_operator_commands_drive_a_running_graph(tmp_path: Path) -> None:
    run = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "msbs_bringup.cli",
            "run",
            "--quiet",
            "--compose",
            # The rig split: one process per node at SCHED_FIFO passed the kernel's
            # real-time budget on 2 vCPUs (tests/graph/test_realtime_faults.py).
            "pairs",
            "--late-limit",
            "100",
            # A stall of a loaded machine's separate processes (a full suite: 75 ms) must
            # not latch the plant's watchdog before the operator's own e-stop is tried.
            "--set",
            "command_hold=0.1",
            "--duration",
            "600",
        ],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        log = tmp_path / "log" / "msbs-run" / "plant+ccd_sensor.log"
        deadline = time.monotonic() + 180
        while not (log.exists() and "starting at step 0" in log.read_text()):
            assert time.monotonic() < deadline and run.poll() is None, "the graph did not start"
            time.sleep(0.1)
        status = msbs("status", "--wait", "90")
        assert status.returncode == 0, status.stderr
        for node in ("plant", "controller", "disturbance_estimator", "ccd_sensor"):
            assert f"{node}: " in status.stdout, status.stdout
        assert "plant latch" in status.stdout and "armed" in status.stdout

        # A loaded full suite's controller took longer than 30 s to serve its parameter
        # service (its executor behind the 2 kHz loop): the waits are bounds, not pauses.
        got = msbs("param", "get", "controller", "k_p", "--wait", "90")
        assert got.returncode == 0 and "controller k_p = " in got.stdout, got.stderr
        assert msbs("param", "set", "plant", "disturbance_amplitude", "0.2").returncode == 0
        assert "0.2" in msbs("param", "get", "plant", "disturbance_amplitude").stdout
        fixed = msbs("param", "set", "controller", "control_period", "0.001")
        assert fixed.returncode == 1 and "refused" in fixed.stderr, fixed.stderr

        stop = msbs("estop")
        assert stop.returncode == 0 and "e-stop latched" in stop.stdout, stop.stderr
        deadline = time.monotonic() + 60
        while "e-stopped" not in (text := msbs("status", "--wait", "90").stdout):
            assert time.monotonic() < deadline, text
        rearm = msbs("rearm")
        assert rearm.returncode == 0 and "re-armed" in rearm.stdout, rearm.stdout + rearm.stderr
    finally:
        os.killpg(run.pid, signal.SIGINT)
        try:
            run.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            os.killpg(run.pid, signal.SIGKILL)
            run.communicate()
