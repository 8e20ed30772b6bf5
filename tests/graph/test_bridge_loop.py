"""hardware_bridge with the loop: the bridge, the estimator and the controller against the
rig emulator (the closed loop against the offline simulator, a silent rig, the e-stop
chain from the bridge's and the controller's services, a restarted controller), and the
rig path composed in one process (msbs_bringup.container, loop_container).

An integration test (several packages' nodes, msbs_bringup), so it lives in tests/graph;
the bridge alone is tests/msbs_rig/test_bridge.py, whose ROS-side harness
(tests/bridge_harness.py) this shares. Everything runs in-process on the conftest's
private ROS domain (the emulator in a thread, the nodes on one EventsExecutor spun by the
test) except the loop_container cases, which start it as a process.
"""

from __future__ import annotations

import json
import math
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from bridge_harness import (
    ENV,
    Listener,
    RecordingPlant,
    add_node_fixture,  # noqa: F401 - the fixtures add_node, executor, listen, spin_until
    executor_fixture,  # noqa: F401
    listen_fixture,  # noqa: F401
    params_for,
    rig,
    spin_until_fixture,  # noqa: F401
)
from conftest import wait_for_line
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rig_doubles import KEY, KEYS

from msbs.analysis import metrics
from msbs.loop.simulator import settings as sim_settings
from msbs.loop.simulator import simulate
from msbs.topics import COMMAND, POSITION, STATE
from msbs_controller.controller_node import ControllerNode
from msbs_estimator.estimator_node import EstimatorNode
from msbs_graph.safety import SAFETY, SAFETY_REPEAT_S, safety_qos
from msbs_interfaces.msg import CoilCommand, SafetyState
from msbs_rig import protocol as rp
from msbs_rig.bridge_node import BridgeNode
from msbs_rig.emulator import RigEmulator
from msbs_rig.emulator_cli import send_fault
from msbs_rig.faults import FaultConfig

KEY_FILE = ""  # set by the key_file fixture: KEY as an operator keeps it


@pytest.fixture(autouse=True, scope="module")
def key_file(tmp_path_factory: pytest.TempPathFactory) -> str:
    global KEY_FILE
    path = tmp_path_factory.mktemp("key") / "rig.key"
    path.write_text(KEY.hex() + "\n")
    path.chmod(0o600)
    KEY_FILE = str(path)
    return KEY_FILE


@dataclass
class Graph:
    emu: RigEmulator
    lines: list[str]
    bridge: BridgeNode
    thread: threading.Thread

    def stop(self) -> None:
        self.emu.stop()
        self.thread.join(10)
        self.emu.close()


@pytest.fixture
def graph(add_node: Callable[..., Any]) -> Iterator[Callable[..., Graph]]:
    """graph(values, duration=None, bridge_params=None, **emulator): lockstep rig emulator
    (thread) + bridge + estimator + controller, running; stopped after the test."""
    running: list[Graph] = []

    def factory(
        values: dict,
        duration: float | None = None,
        bridge_params: dict | None = None,
        **emu_kw: Any,
    ) -> Graph:
        emu, lines = rig(values, mode="lockstep", **emu_kw)
        bridge = add_node(
            BridgeNode,
            key_file=KEY_FILE,
            **params_for(
                BridgeNode,
                values,
                lockstep=True,
                bind_port=0,
                rig_port=emu.address[1],
                **(bridge_params or {}),
            ),
        )
        emu.set_host(*bridge.link.address)
        add_node(EstimatorNode, **params_for(EstimatorNode, values, lockstep=True))
        add_node(ControllerNode, **params_for(ControllerNode, values, lockstep=True))
        t = threading.Thread(target=emu.run, kwargs={"duration": duration}, daemon=True)
        g = Graph(emu, lines, bridge, t)
        running.append(g)
        t.start()
        return g

    yield factory
    for g in running:
        g.stop()


# The e-stop cases re-arm, and a re-arm is refused while the rod is out of the gap. At 0 V
# nothing holds the rod, so they stop a settled hover with no load: stopped at sample 1000,
# it coasted at 13 mm/s and reached the wall 18 500 samples later (measured). Stopped at
# sample 100 under the square load, the rod left the gap 2 370 samples later, when the load
# came on, and a CI run slow enough to re-arm after that was refused (rightly): the test
# raced the physics.
HOVER = sim_settings("paper-sim", "none", "dfcf")
SETTLED = 1000  # samples before the e-stop


def stopped(g: Graph) -> str:
    """How far the rig stepped the rod at 0 V, for a refused re-arm's message."""
    return f"rig at step {g.bridge.link.last_step}, rod at x = {g.emu.plant.x:.4f} m"


def hovering(graph: Callable[..., Graph], seen: Listener, spin_until: Callable[..., bool]) -> Graph:
    """The lockstep graph holding the unloaded rod, settled, with `seen` listening."""
    g = graph(HOVER)
    assert spin_until(lambda: len(seen.state) >= SETTLED, 60.0)
    return g


# -- closed loop ----------------------------------------------------------------------------
def test_graph_against_the_emulator_holds_the_rod_and_matches_the_simulator(
    graph: Callable[..., Graph], spin_until: Callable[..., bool]
) -> None:
    """bridge + rig_emulator (lockstep) + estimator + controller under the square load:
    the rod stays in the gap and its swing is the offline simulator's, within 10 %."""
    values = sim_settings("paper-sim", "square", "dfcf")
    duration = 3.0  # one whole period of the square load: on at 1 s, off at 2 s
    # Generous timeouts: a descheduled test process must not turn into 0 V steps that
    # the offline loop does not have.
    g = graph(values, duration, {"sample_timeout": 5.0}, lockstep_timeout=2.0)
    start = time.perf_counter()
    assert spin_until(lambda: not g.thread.is_alive(), 120.0)
    wall = time.perf_counter() - start
    plant = g.emu.plant
    assert isinstance(plant, RecordingPlant)
    steps = round(duration / float(values["control_period"]))
    assert len(plant.xs) == steps
    assert plant.in_gap and all(plant.x_lo < x < plant.x_hi for x in plant.xs)
    dt = float(values["control_period"])
    t = [k * dt for k in range(steps)]
    ours = metrics.compute(t, plant.xs, float(values["target"]), [0.0] * steps, None)
    sim = simulate(values, duration).metrics()
    swing, ref = float(ours["swing_mm"]), float(sim["swing_mm"])  # type: ignore[arg-type]
    rig_c = g.emu.counters
    print(
        f"bridge graph: swing {swing:.4f} mm vs simulator {ref:.4f} mm "
        f"({(swing / ref - 1) * 100:+.2f} %), {steps} steps in {wall:.1f} s wall, "
        f"lockstep timeouts {rig_c.lockstep_timeouts}"
    )
    assert abs(swing / ref - 1.0) < 0.10
    c = g.bridge.link.counters
    assert c.consistent() and c.dropped == 0 and c.stale_events == 0
    assert g.bridge.forwarded + g.bridge.held == c.samples
    assert g.bridge.loop_errors == 0


# -- faults ---------------------------------------------------------------------------------
def test_silence_commands_zero_flags_stale_then_recovers(
    graph: Callable[..., Graph], listen: Callable[..., Listener], spin_until: Callable[..., bool]
) -> None:
    values = sim_settings("paper-sim", "square", "dfcf")
    seen = listen(POSITION, COMMAND)
    g = graph(values)
    emu, bridge = g.emu, g.bridge
    assert spin_until(lambda: len(seen.position) >= 200, 30.0)
    send_fault(FaultConfig(silence_s=1.0), "127.0.0.1", emu.address[1], KEYS)

    # Within sample_timeout (auto in lockstep: 0.5 s) the link is stale, flagged on
    # /diagnostics at once, and every command the rig gets is 0 V without ENABLE.
    assert spin_until(lambda: seen.diag().get("state") == "stale", 5.0)
    level, message, _ = seen.diagnostics[-1]
    assert level == 1 and "stale" in message
    assert spin_until(
        lambda: (
            emu.cmd is not None and emu.cmd.voltage == 0.0 and not emu.cmd.flags & rp.CMD_ENABLE
        ),
        2.0,
    )
    # The sample that did not come is published invalid; the controller answers it with
    # its held command (input_hold: degraded, not chopped), which the stale link zeroes.
    assert spin_until(lambda: any(not p[2] for p in seen.position), 2.0)
    marker = next(p for p in seen.position if not p[2])
    i_marker = seen.position.index(marker)
    assert math.isnan(marker[1]) and marker[0] == seen.position[i_marker - 1][0] + 1

    # Traffic returns: the link recovers and enabled commands reach the rig again.
    assert spin_until(lambda: seen.diag().get("state") == "ok", 5.0)
    assert spin_until(lambda: len(seen.position) > i_marker + 100, 30.0)
    assert emu.cmd is not None and emu.cmd.flags & rp.CMD_ENABLE
    after = seen.position[i_marker + 1 :]
    # The controller answers the invalid sample, if at all, flagged invalid input (held).
    answers = [c for c in seen.command if c.sample_index == marker[0]]
    assert all(c.status == CoilCommand.STATUS_INVALID_INPUT for c in answers), answers
    assert all(p[2] and math.isfinite(p[1]) for p in after)
    assert after[0][0] > marker[0]  # the rig kept stepping (with 0 V) during the silence
    c = bridge.link.counters
    assert (c.stale_events, c.recoveries) == (1, 1) and bridge.markers == 1
    assert c.commands_zeroed > 0 and emu.plant.in_gap
    assert seen.diagnostics[-1][0] == 0, seen.diagnostics[-1]


def test_estop_service_holds_zero_volt_until_rearm(
    graph: Callable[..., Graph], listen: Callable[..., Listener], spin_until: Callable[..., bool]
) -> None:
    seen = listen(STATE)
    g = hovering(graph, seen, spin_until)
    emu = g.emu
    assert any(s.voltage != 0.0 for s in seen.state)
    r = seen.call(spin_until, "/plant/estop")
    assert r.success and "0 V until ~/rearm" in r.message
    k_estop = g.bridge.link.last_step + 1  # the rig applies the e-stop from this step on
    assert spin_until(lambda: seen.state[-1].step >= k_estop + 200, 30.0)
    held = [s for s in seen.state if s.step > k_estop + 2]
    assert held and all(s.voltage == 0.0 for s in held)  # what the rig applied
    assert emu.estop and emu.cmd is not None and emu.cmd.flags & rp.CMD_ESTOP
    assert spin_until(lambda: "estop" in seen.diag().get("rig_status", ""), 3.0)
    assert seen.diag()["estopped"] == "true"
    assert seen.diagnostics[-1][0] == 2 and "e-stopped" in seen.diagnostics[-1][1]

    r = seen.call(spin_until, "/plant/rearm")
    assert r.success and r.message.startswith("re-armed"), (r.message, stopped(g))
    k_rearm = g.bridge.link.last_step
    assert spin_until(lambda: any(s.voltage != 0.0 for s in seen.state if s.step > k_rearm), 10.0)
    assert not emu.estop and not g.bridge.link.estopped
    r = seen.call(spin_until, "/plant/rearm")
    assert r.success and "nothing to re-arm" in r.message
    assert g.bridge.link.counters.estops == 1


def node_named(executor: Any, name: str) -> Any:
    return next(n for n in executor.get_nodes() if n.get_name() == name)


def test_a_restarted_controller_comes_up_stopped_while_the_bridge_is_stopped(
    graph: Callable[..., Graph],
    add_node: Any,
    executor: Any,
    listen: Callable[..., Listener],
    spin_until: Callable[..., bool],
) -> None:
    """Issue 12: the latch lived only in the controller process and was lost when it
    restarted. Now the bridge holds it, the rig holds the stop, and a controller started
    while the bridge is latched comes up e-stopped; only /plant/rearm clears the chain."""
    seen = listen(STATE, COMMAND)
    g = hovering(graph, seen, spin_until)
    assert seen.call(spin_until, "/plant/estop").success
    add_node.remove(node_named(executor, "controller"))  # the controller process dies
    k_gone = g.bridge.link.last_step
    # No controller: the rig times out each lockstep step with 0 V; it holds its latch.
    assert spin_until(lambda: g.bridge.link.last_step >= k_gone + 3, 30.0)
    assert g.emu.estop and g.emu.cmd is not None and g.emu.cmd.flags & rp.CMD_ESTOP
    ctl = add_node(ControllerNode, **params_for(ControllerNode, HOVER, lockstep=True))
    # From the TRANSIENT_LOCAL sample, or the once-a-second repeat if that one did not
    # reach it (a full suite under load once waited 5 s for it in vain).
    assert spin_until(lambda: ctl.bridge_estopped and ctl.ctl.estopped, 30.0)
    # Its very first answers may go out before the latched state reached it (discovery
    # order); the bridge sends each as 0 V with ESTOP, and soon the controller itself
    # commands nothing.
    n = len(seen.command)
    assert spin_until(lambda: len(seen.command) >= n + 30, 30.0)
    after = seen.command[-10:]
    assert all(c.status == CoilCommand.STATUS_ESTOP and c.voltage == 0.0 for c in after)
    assert g.emu.estop and all(s.voltage == 0.0 for s in seen.state if s.step > k_gone + 2)
    r = seen.call(spin_until, "/controller/rearm")
    assert not r.success and "/plant/rearm" in r.message and ctl.ctl.estopped
    r = seen.call(spin_until, "/plant/rearm")
    assert r.success, (r.message, stopped(g))
    k = g.bridge.link.last_step
    assert spin_until(lambda: any(s.voltage != 0.0 for s in seen.state if s.step > k), 10.0)
    assert not ctl.ctl.estopped and not g.emu.estop and not g.bridge.link.estopped


def test_the_bridge_repeats_its_latch_for_a_node_that_missed_it(
    graph: Callable[..., Graph], listen: Callable[..., Listener], spin_until: Callable[..., bool]
) -> None:
    """A node that did not get the latch as TRANSIENT_LOCAL history (here: a VOLATILE
    reader, which never gets history) still learns it: /msbs/safety is published on every
    change and again every SAFETY_REPEAT_S while nothing changes. Before, it went out on
    change only, and a restarted controller that missed the one historical sample under
    load never heard of the latch."""
    values = sim_settings("paper-sim", "square", "dfcf")
    seen = listen(STATE)
    g = graph(values)
    assert spin_until(lambda: len(seen.state) >= 100, 30.0)
    assert seen.call(spin_until, "/plant/estop").success
    assert spin_until(lambda: g.bridge.link.estopped and g.emu.estop, 10.0)
    missed: list[SafetyState] = []
    seen.node.create_subscription(
        SafetyState,
        SAFETY,
        missed.append,
        QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=10,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        ),
    )
    # Three: one may still be a change (the rig's own ESTOP flag arriving); the latch
    # itself changed before this reader existed, so the rest are repeats.
    assert spin_until(lambda: len(missed) >= 3, 10.0 + 3 * SAFETY_REPEAT_S)
    assert all(m.estopped and m.reason == "~/estop service" for m in missed)


def test_the_controllers_estop_reaches_the_rig_and_rearm_is_at_the_bridge(
    graph: Callable[..., Graph], listen: Callable[..., Listener], spin_until: Callable[..., bool]
) -> None:
    seen = listen(STATE)
    g = hovering(graph, seen, spin_until)
    assert seen.call(spin_until, "/controller/estop").success
    assert spin_until(lambda: g.bridge.link.estopped and g.emu.estop, 5.0)
    assert g.bridge.link.estop_reason == "the controller's e-stop"
    safety: list[Any] = []
    seen.node.create_subscription(SafetyState, SAFETY, safety.append, safety_qos())
    assert spin_until(lambda: bool(safety) and safety[-1].estopped, 5.0)  # late: still got it
    assert safety[-1].reason == "the controller's e-stop"
    r = seen.call(spin_until, "/controller/rearm")
    assert not r.success and "plant holds the e-stop" in r.message
    r = seen.call(spin_until, "/plant/rearm")
    assert r.success, (r.message, stopped(g))
    assert spin_until(lambda: not safety[-1].estopped, 5.0)
    k = g.bridge.link.last_step
    assert spin_until(lambda: any(s.voltage != 0.0 for s in seen.state if s.step > k), 10.0)
    assert not g.emu.estop and not g.bridge.link.estopped


# -- composed with the loop (msbs_bringup.container) --------------------------------------
def test_the_composed_rig_loop_answers_every_sample_in_real_time(
    add_node: Callable[..., Any], spin_until: Callable[..., bool]
) -> None:
    """The container's rig members (hardware_bridge, disturbance_estimator, controller)
    on one executor, in real time, against the emulator (thread): the rig accepts the
    commands answering its samples and times their round trip; nothing is dropped."""
    from msbs_bringup.container import member_classes
    from msbs_bringup.node_registry import graph_layout, graph_nodes, member

    values = sim_settings("paper-sim", "square", "dfcf")
    rows = {row[2]: row for row in graph_nodes(rig=True)}
    group = tuple(member(rows[n]) for n in graph_layout("all", rig=True)[0])
    assert group == ("hardware_bridge", "disturbance_estimator", "controller")
    classes = member_classes(group)
    emu, _lines = rig(values, mode="realtime")
    bridge = add_node(
        classes["hardware_bridge"],
        key_file=KEY_FILE,
        **params_for(BridgeNode, values, bind_port=0, rig_port=emu.address[1]),
    )
    emu.set_host(*bridge.link.address)
    for name in group[1:]:
        add_node(classes[name], **params_for(classes[name], values))
    t = threading.Thread(target=emu.run, daemon=True)
    t.start()
    try:
        # 400 answers: 0.2 s of the loop; generous bound for a loaded machine.
        assert spin_until(lambda: emu.round_trip.n >= 400, 60.0), emu.stats()
    finally:
        emu.stop()
        t.join(10)
        emu.close()
    stats = emu.stats()
    assert stats["commands_accepted"] >= 400 and stats["commands_rejected"] == 0, stats
    assert stats["round_trip_timed"] >= stats["round_trip_samples"] >= 400, stats
    c = bridge.link.counters
    assert c.consistent() and c.dropped == 0 and bridge.loop_errors == 0
    assert c.commands_sent >= 400


def test_loop_container_composes_the_rig_path_in_lockstep(workspace: Path, tmp_path: Path) -> None:
    """`loop_container --nodes hardware_bridge,disturbance_estimator,controller` against
    `rig_emulator` in its own process, lockstep: every step is answered, none times out,
    and --stats reports it."""
    key = tmp_path / "rig.key"
    subprocess.run(
        [sys.executable, "-m", "msbs_rig.emulator_cli", "--make-key", str(key)],
        check=True,
        capture_output=True,
        env=ENV,
    )
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b,
    ):
        a.bind(("127.0.0.1", 0))
        b.bind(("127.0.0.1", 0))
        rig_port, host_port = a.getsockname()[1], b.getsockname()[1]
    host = subprocess.Popen(
        [
            str(workspace / "install" / "lib" / "msbs_bringup" / "loop_container"),
            "--nodes",
            "hardware_bridge,disturbance_estimator,controller",
            "--ros-args",
            "-p",
            "lockstep:=true",
            "-p",
            f"key_file:={key}",
            "-p",
            f"bind_port:={host_port}",
            "-p",
            f"rig_port:={rig_port}",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    stats_file = tmp_path / "stats.json"
    try:
        wait_for_line(host, "started (")
        rig_proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "msbs_rig.emulator_cli",
                "--mode",
                "lockstep",
                "--lockstep-timeout",
                "5",
                "--port",
                str(rig_port),
                "--host-port",
                str(host_port),
                "--key-file",
                str(key),
                "--duration",
                "0.25",
                "--stats",
                str(stats_file),
            ],
            capture_output=True,
            text=True,
            timeout=180,
            env=ENV,
        )
    finally:
        host.send_signal(signal.SIGINT)
        try:
            out, _ = host.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            host.kill()
            out, _ = host.communicate()
    assert rig_proc.returncode == 0, rig_proc.stderr
    stats = json.loads(stats_file.read_text())
    steps = 500  # 0.25 s at 2 kHz
    assert stats["steps"] == steps and stats["lockstep_timeouts"] == 0, stats
    assert stats["round_trip_timed"] == steps == stats["round_trip_samples"], stats
    assert "round_trip p50/p99/max" in rig_proc.stdout, rig_proc.stdout
    assert host.returncode == 0 and "Traceback" not in out, out


def test_loop_container_refuses_the_bridge_next_to_the_plant(workspace: Path) -> None:
    """Both are node `plant`: one process cannot hold both, and it says which to drop."""
    proc = subprocess.run(
        [
            str(workspace / "install" / "lib" / "msbs_bringup" / "loop_container"),
            "--nodes",
            "plant,hardware_bridge,controller",
            "--ros-args",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert "plant and hardware_bridge are both node 'plant'" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
