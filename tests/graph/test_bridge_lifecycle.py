"""hardware_bridge as a managed (lifecycle) node, against the rig emulator: every
transition through the node's own lifecycle services, judged by the voltage the
emulated rig applied to its coil at each state (docs/bridge.md, "Lifecycle").

- UNCONFIGURED and a configured INACTIVE bridge never drive the coil: no COMMAND reaches
  the rig (a lockstep rig does not even leave step 0);
- ACTIVE passes the bound controller's voltage;
- deactivate ramps it to 0 V over safe_ramp (exactly, in lockstep) and keeps 0 V without
  the rig latching; activate again drives the coil again;
- cleanup closes the link, configure opens a new session; shutdown from ACTIVE ramps
  first; every state after the coil was driven leaves it at 0 V;
- a configure that fails (a wrong key, no rig listening) returns FAILURE, names the
  reason in `last_transition_error` and /diagnostics, sends no COMMAND, and a configure
  after the fix succeeds; `msbs run --rig` reports such a failure with its reason and
  exit code 2.

Everything runs in-process on the conftest's private ROS domain (the emulator in a
thread) except the `msbs run` case, which starts the graph as processes.
"""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rig_doubles import KEY
from trigger_call import spun

from msbs.loop.simulator import settings as sim_settings
from msbs.plant.model import Plant, PlantSettings
from msbs.runtime.coil_guard import writer_identity
from msbs.topics import COMMAND, DIAGNOSTICS, POSITION
from msbs_controller.controller_node import ControllerNode
from msbs_estimator.estimator_node import EstimatorNode
from msbs_graph.parameters import overrides
from msbs_graph.process import make_executor
from msbs_interfaces.msg import CoilCommand, PositionMeasurement
from msbs_rig.bridge_node import BridgeNode
from msbs_rig.emulator import TABLE as RIG_TABLE
from msbs_rig.emulator import EmulatorConfig, RigEmulator

U = 5.0  # [V], what the test's controller answers every sample with
PERIOD = 0.002  # [s], real time: 500 Hz, so an in-process test loop keeps up


class AppliedPlant(Plant):
    """The emulator's plant, keeping the voltage applied over every step (what the coil
    got, after the rig's guard and limits)."""

    def __init__(self, p: dict) -> None:
        super().__init__(PlantSettings.from_values(p))
        self.us: list[float] = []

    def step(self, u: float, f_d: float) -> None:
        self.us.append(u)
        super().step(u, f_d)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def key_file(tmp_path: Path, key: bytes, name: str = "rig.key") -> str:
    path = tmp_path / name
    path.write_text(key.hex() + "\n")
    path.chmod(0o600)
    return str(path)


@pytest.fixture
def executor(ros_context: Any) -> Iterator[Any]:
    """The graph's own executor choice (EventsExecutor, served with spin_once)."""
    ex = make_executor("events", ros_context)
    yield ex
    ex.shutdown()


@pytest.fixture
def spin_until(executor: Any) -> Callable[..., bool]:
    return spun(executor)


@pytest.fixture
def add_node(ros_context: Any, executor: Any) -> Iterator[Callable[..., Any]]:
    """add_node(cls, **params) or add_node(name): a node in the test's executor,
    destroyed (the bridge: shut down first) after the test."""
    nodes: list[Any] = []

    def factory(cls: type | str, **params: object) -> Any:
        if isinstance(cls, str):
            node = Node(cls, context=ros_context)
        else:
            node = cls(context=ros_context, parameter_overrides=overrides(params))
        nodes.append(node)
        executor.add_node(node)
        return node

    yield factory
    for node in reversed(nodes):
        executor.remove_node(node)
        node.destroy_node()


class Rig:
    """The emulator in a thread, its plant recording the applied voltage."""

    def __init__(self, values: dict, host_port: int, **kw: Any) -> None:
        kw.setdefault("command_hold", 0.5)  # a late test loop is held, never ramped
        cfg = EmulatorConfig(
            preset=str(values["preset"]),
            port=0,
            host_port=host_port,
            key=KEY,
            overrides={k: v for k, v in values.items() if k in RIG_TABLE},
            **kw,
        )
        self.lines: list[str] = []
        self.emu = RigEmulator(cfg, log=self.lines.append)
        self.plant = AppliedPlant(self.emu.p)
        self.emu.plant = self.plant
        self.port = self.emu.address[1]
        self.thread = threading.Thread(target=self.emu.run, daemon=True)
        self.thread.start()

    @property
    def us(self) -> list[float]:
        return self.plant.us

    def stop(self) -> None:
        self.emu.stop()
        self.thread.join(10)
        self.emu.close()


@pytest.fixture
def rigs() -> Iterator[Callable[..., Rig]]:
    started: list[Rig] = []

    def factory(values: dict, host_port: int, **kw: Any) -> Rig:
        r = Rig(values, host_port, **kw)
        started.append(r)
        return r

    yield factory
    for r in started:
        r.stop()


class Manager:
    """A lifecycle manager for /plant over its services (as `msbs run --rig` drives it),
    with the bridge's /diagnostics and the positions it publishes."""

    def __init__(self, node: Node, spin_until: Callable[..., bool]) -> None:
        self.node = node
        self.spin_until = spin_until
        self.change = node.create_client(ChangeState, "/plant/change_state")
        self.get = node.create_client(GetState, "/plant/get_state")
        self.diagnostics: list[tuple[int, str, dict[str, str]]] = []
        self.positions: list[int] = []
        node.create_subscription(DiagnosticArray, DIAGNOSTICS, self._diag, 100)
        node.create_subscription(
            PositionMeasurement,
            POSITION,
            lambda m: self.positions.append(m.sample_index),
            QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=10000,
                reliability=ReliabilityPolicy.RELIABLE,
            ),
        )
        assert spin_until(lambda: self.change.service_is_ready() and self.get.service_is_ready())

    def _diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name == "plant":
                level = st.level[0] if isinstance(st.level, bytes) else int(st.level)
                self.diagnostics.append((level, st.message, {kv.key: kv.value for kv in st.values}))

    def _call(self, client: Any, request: Any, timeout: float = 30.0) -> Any:
        future = client.call_async(request)
        assert self.spin_until(future.done, timeout), "no answer"
        return future.result()

    def state(self) -> str:
        return str(self._call(self.get, GetState.Request()).current_state.label)

    def transition(self, transition_id: int) -> bool:
        request = ChangeState.Request(transition=Transition(id=transition_id))
        return bool(self._call(self.change, request).success)


def controller(add_node: Callable[..., Any]) -> Any:
    """The bound controller, simplest form: answers every position with U volts."""
    node = add_node("controller")
    me = writer_identity("/controller")
    pub = node.create_publisher(CoilCommand, COMMAND, 10)

    def answer(m: PositionMeasurement) -> None:
        cmd = CoilCommand(sample_index=m.sample_index, voltage=U)
        cmd.header.frame_id = me
        pub.publish(cmd)

    node.create_subscription(PositionMeasurement, POSITION, answer, 10)
    return node


def settle(spin_until: Callable[..., bool], rig: Rig, steps: int, timeout: float = 30.0) -> int:
    """Spin until the rig has stepped `steps` more periods; the step count then."""
    n0 = len(rig.us)
    assert spin_until(lambda: len(rig.us) >= n0 + steps, timeout), (len(rig.us), rig.lines)
    return len(rig.us)


def ramp_values(u0: float, steps: int) -> list[float]:
    """CoilGuard's ramp (and the bridge's Park): u0 (1 - j/(steps+1)), j = 1..steps."""
    return [u0 * (1.0 - j / (steps + 1)) for j in range(1, steps + 1)]


# -- the walk, real time --------------------------------------------------------------------
def test_every_transition_in_real_time_drives_the_coil_only_while_active(
    add_node: Callable[..., Any],
    rigs: Callable[..., Rig],
    spin_until: Callable[..., bool],
    tmp_path: Path,
) -> None:
    """UNCONFIGURED -> configure -> INACTIVE -> activate -> ACTIVE -> deactivate ->
    INACTIVE -> activate -> ACTIVE -> shutdown -> FINALIZED, each through
    /plant/change_state, against a real-time emulator at 500 Hz."""
    values = {**sim_settings("paper-sim", "none", "pid"), "control_period": PERIOD}
    host_port = free_udp_port()
    rig = rigs(values, host_port)
    bridge = add_node(
        BridgeNode,
        preset="paper-sim",
        control_period=PERIOD,
        key_file=key_file(tmp_path, KEY),
        bind_port=host_port,
        rig_port=rig.port,
        autostart=False,
        handshake_timeout=10.0,
        # A loaded machine may delay the in-process loop: the link is not stale and the
        # guard holds, neither chops (the rig's guard likewise, Rig below).
        sample_timeout=1.0,
        command_hold=0.5,
    )
    ramp_steps = bridge.guard.ramp_steps
    assert ramp_steps == round(0.05 / PERIOD)  # safe_ramp's default, 50 ms
    m = Manager(add_node("manager"), spin_until)
    controller(add_node)

    # UNCONFIGURED: no socket, nothing sent; the rig steps with 0 V.
    assert m.state() == "unconfigured" and not bridge.configured
    settle(spin_until, rig, 100)
    assert set(rig.us) == {0.0} and rig.emu.counters.commands_accepted == 0

    # configure: the handshake is done (both sides bound), still nothing drives the coil.
    assert m.transition(Transition.TRANSITION_CONFIGURE)
    assert m.state() == "inactive" and bridge.link.bound
    assert rig.emu.endpoint.bound
    settle(spin_until, rig, 100)
    assert set(rig.us) == {0.0} and rig.emu.counters.commands_accepted == 0
    assert m.positions == []  # inactive: nothing on the loop's topics
    assert spin_until(lambda: any(d[2].get("lifecycle") == "inactive" for d in m.diagnostics))

    # activate: the controller's voltage reaches the coil.
    k_on = len(rig.us)
    assert m.transition(Transition.TRANSITION_ACTIVATE)
    assert m.state() == "active"
    assert spin_until(lambda: rig.us[k_on:].count(U) >= 100, 30.0), rig.lines
    assert set(rig.us[k_on:]) <= {0.0, U}  # 0 V until the first command, then U held

    # deactivate: ramped to 0 V over safe_ramp, then 0 V; no latch at the rig.
    assert m.transition(Transition.TRANSITION_DEACTIVATE)
    assert m.state() == "inactive"
    k_off = len(rig.us)
    settle(spin_until, rig, 3 * ramp_steps)
    us = rig.us
    last_u = max(i for i in range(k_off) if us[i] == U)
    tail = us[last_u + 1 :]
    first_zero = tail.index(0.0)
    between = tail[:first_zero]
    allowed = ramp_values(U, ramp_steps)
    assert all(any(math.isclose(u, a) for a in allowed) for u in between), between
    assert between == sorted(between, reverse=True)  # down only (a late answer is held)
    assert len(between) >= 3, between  # a ramp, not a chop (batched answers skip values)
    assert set(tail[first_zero:]) == {0.0} and len(tail[first_zero:]) >= ramp_steps
    assert not rig.emu.estop, rig.lines  # the bridge answers 0 V: the rig's watchdog is fed
    n_pos = len(m.positions)
    settle(spin_until, rig, 50)
    assert len(m.positions) <= n_pos + 2  # in flight at the switch, then nothing

    # activate again: the coil is driven again.
    k_on = len(rig.us)
    assert m.transition(Transition.TRANSITION_ACTIVATE)
    assert spin_until(lambda: rig.us[k_on:].count(U) >= 50, 30.0), rig.lines

    # shutdown from ACTIVE: the same ramp first, then 0 V and the link closed.
    assert m.transition(Transition.TRANSITION_ACTIVE_SHUTDOWN)
    assert bridge.lifecycle_state == "finalized" and not bridge.configured
    assert bridge.link.sock.fileno() < 0
    k_end = len(rig.us)
    settle(spin_until, rig, 50)
    last_u = max(i for i in range(k_end) if rig.us[i] == U)
    down = rig.us[last_u + 1 :]
    assert len(down[: down.index(0.0)]) >= 3, down[: ramp_steps + 2]
    assert set(rig.us[k_end:]) == {0.0}


def test_cleanup_closes_the_link_and_a_new_configure_binds_a_new_session(
    add_node: Callable[..., Any],
    rigs: Callable[..., Rig],
    spin_until: Callable[..., bool],
    tmp_path: Path,
) -> None:
    """... ACTIVE -> deactivate -> cleanup -> UNCONFIGURED (0 V, the socket closed) ->
    configure (a new session with the same rig) -> INACTIVE -> shutdown; and the link's
    parameters change only while unconfigured."""
    values = {**sim_settings("paper-sim", "none", "pid"), "control_period": PERIOD}
    host_port = free_udp_port()
    rig = rigs(values, host_port)
    bridge = add_node(
        BridgeNode,
        preset="paper-sim",
        control_period=PERIOD,
        key_file=key_file(tmp_path, KEY),
        bind_port=host_port,
        rig_port=rig.port,
        autostart=False,
        sample_timeout=1.0,
        command_hold=0.5,
    )
    m = Manager(add_node("manager"), spin_until)
    controller(add_node)
    assert m.transition(Transition.TRANSITION_CONFIGURE)
    # Configured: the link's parameters are fixed until a cleanup, and say so.
    r = bridge.set_parameters([Parameter("bind_port", value=host_port + 1)])[0]
    assert not r.successful and "only while the bridge is unconfigured" in r.reason
    assert m.transition(Transition.TRANSITION_ACTIVATE)
    k_on = len(rig.us)
    assert spin_until(lambda: rig.us[k_on:].count(U) >= 50, 30.0), rig.lines
    assert m.transition(Transition.TRANSITION_DEACTIVATE)
    assert m.transition(Transition.TRANSITION_CLEANUP)
    assert m.state() == "unconfigured" and not bridge.configured
    assert bridge.link.sock.fileno() < 0
    k_closed = len(rig.us)
    settle(spin_until, rig, 100)
    assert set(rig.us[k_closed:]) == {0.0}
    sessions = rig.emu.endpoint.sessions

    # Unconfigured: the parameters may change, and configure takes them.
    r = bridge.set_parameters([Parameter("handshake_timeout", value=10.0)])[0]
    assert r.successful
    assert m.transition(Transition.TRANSITION_CONFIGURE)
    assert m.state() == "inactive" and bridge.link.bound
    assert rig.emu.endpoint.sessions == sessions + 1  # the rig heard a new host run
    settle(spin_until, rig, 50)
    assert set(rig.us[k_closed:]) == {0.0}
    assert m.transition(Transition.TRANSITION_INACTIVE_SHUTDOWN)
    assert bridge.lifecycle_state == "finalized" and bridge.link.sock.fileno() < 0
    settle(spin_until, rig, 50)
    assert set(rig.us[k_closed:]) == {0.0}


# -- lockstep: configure never steps the rig; the ramp exactly --------------------------------
def test_lockstep_configure_leaves_the_rig_at_step_0_and_deactivate_ramps_exactly(
    add_node: Callable[..., Any],
    rigs: Callable[..., Rig],
    spin_until: Callable[..., bool],
    tmp_path: Path,
) -> None:
    """A lockstep rig holds step 0 until the host's first command: after configure it
    still does (no COMMAND went out). With the real estimator and controller the loop
    runs once active; deactivate answers the rig's steps with CoilGuard's ramp from the
    controller's last voltage, value for value, then 0 V."""
    values = sim_settings("paper-sim", "square", "dfcf")
    host_port = free_udp_port()
    rig = rigs(values, host_port, mode="lockstep", lockstep_timeout=1.0)
    bridge = add_node(
        BridgeNode,
        **{k: v for k, v in values.items() if k in BridgeNode.TABLE.names() or k == "preset"},
        key_file=key_file(tmp_path, KEY),
        bind_port=host_port,
        rig_port=rig.port,
        autostart=False,
        lockstep=True,
        handshake_timeout=10.0,
        sample_timeout=5.0,
    )
    for cls in (EstimatorNode, ControllerNode):
        names = set(cls.TABLE.names()) | {"preset"}
        add_node(cls, **{k: v for k, v in values.items() if k in names}, lockstep=True)
    m = Manager(add_node("manager"), spin_until)
    assert m.transition(Transition.TRANSITION_CONFIGURE)
    assert bridge.link.bound
    assert spin_until(lambda: bridge.held >= 2, 10.0)  # step 0 offered again, kept back
    assert rig.emu.plant.k == 0 and rig.us == [] and rig.emu.counters.commands_accepted == 0

    assert m.transition(Transition.TRANSITION_ACTIVATE)
    settle(spin_until, rig, 400, 120.0)
    assert any(u != 0.0 for u in rig.us)

    assert m.transition(Transition.TRANSITION_DEACTIVATE)
    k = len(rig.us)
    steps = bridge.guard.ramp_steps
    settle(spin_until, rig, 3, 30.0)  # past the ramp: lockstep timeouts with 0 V
    us = rig.us
    # The ramp answered the rig's newest sample at the switch: it starts there, from the
    # controller's last voltage (the one before it), within the steps up to the switch.
    start = next(
        i
        for i in range(k - steps, 0, -1)
        if us[i : i + steps] == pytest.approx(ramp_values(us[i - 1], steps), abs=1e-12)
    )
    u0 = us[start - 1]
    assert u0 != 0.0 and set(us[start + steps :]) == {0.0}, us[start - 2 : start + steps + 2]
    assert not rig.emu.estop
    assert m.transition(Transition.TRANSITION_INACTIVE_SHUTDOWN)
    assert bridge.lifecycle_state == "finalized"


# -- configure that fails ---------------------------------------------------------------------
def test_a_configure_with_the_wrong_key_fails_naming_it_and_drives_nothing(
    add_node: Callable[..., Any],
    rigs: Callable[..., Rig],
    spin_until: Callable[..., bool],
    tmp_path: Path,
) -> None:
    values = {**sim_settings("paper-sim", "none", "pid"), "control_period": PERIOD}
    host_port = free_udp_port()
    rig = rigs(values, host_port)
    wrong = key_file(tmp_path, bytes(31 - i for i in range(32)), "wrong.key")
    bridge = add_node(
        BridgeNode,
        preset="paper-sim",
        control_period=PERIOD,
        key_file=wrong,
        bind_port=host_port,
        rig_port=rig.port,
        autostart=False,
        handshake_timeout=2.5,  # over the rig's HELLO period (1 s)
    )
    m = Manager(add_node("manager"), spin_until)
    assert not m.transition(Transition.TRANSITION_CONFIGURE)
    assert m.state() == "unconfigured" and not bridge.configured
    why = bridge.last_transition_error
    assert why.startswith("configure failed: no handshake with the rig within 2.5 s")
    assert "failed authentication (bad_tag)" in why and f"key_file {wrong} is not" in why
    # Readable on /diagnostics, as ERROR.
    assert spin_until(lambda: bool(m.diagnostics) and m.diagnostics[-1][1] == why)
    level, _message, kv = m.diagnostics[-1]
    assert level == 2 and kv["last_transition_error"] == why and kv["lifecycle"] != "inactive"
    assert bridge.link.sock.fileno() < 0  # the failed configure's socket is closed
    assert set(rig.us) == {0.0} and rig.emu.counters.commands_accepted == 0
    assert rig.emu.counters.commands_rejected > 0  # the HELLOs it could not authenticate

    # The fix while unconfigured: the right key, then configure succeeds.
    r = bridge.set_parameters([Parameter("key_file", value=key_file(tmp_path, KEY))])[0]
    assert r.successful, r.reason
    assert m.transition(Transition.TRANSITION_CONFIGURE)
    assert m.state() == "inactive" and bridge.last_transition_error == ""
    assert spin_until(lambda: m.diagnostics[-1][2].get("last_transition_error") == "none")


def test_a_configure_with_no_rig_listening_fails_naming_the_rig(
    add_node: Callable[..., Any], spin_until: Callable[..., bool], tmp_path: Path
) -> None:
    rig_port = free_udp_port()  # nothing listens there
    bridge = add_node(
        BridgeNode,
        key_file=key_file(tmp_path, KEY),
        bind_port=0,
        rig_port=rig_port,
        autostart=False,
        handshake_timeout=0.5,
    )
    m = Manager(add_node("manager"), spin_until)
    assert not m.transition(Transition.TRANSITION_CONFIGURE)
    assert m.state() == "unconfigured"
    why = bridge.last_transition_error
    assert why.startswith("configure failed: no handshake with the rig within 0.5 s: nothing")
    assert f"from the rig at 127.0.0.1:{rig_port}" in why
    assert bridge.link.counters.commands_sent == 0
    # Not active, so no command is taken, and a re-arm has nothing to confirm it.
    assert not bridge.active
    assert spin_until(lambda: bool(m.diagnostics) and m.diagnostics[-1][1] == why)


def test_autostart_refuses_a_bad_key_at_start_up_as_before(
    add_node: Callable[..., Any], tmp_path: Path
) -> None:
    """`ros2 run hardware_bridge` (autostart): a configure that fails is the exit-2
    refusal it always was, with the same reason."""
    from msbs.params import ParamError

    with pytest.raises(ParamError, match="configure failed: key_file: rig key file .* does not"):
        add_node(BridgeNode, key_file=str(tmp_path / "none.key"), bind_port=0)


def test_shutdown_while_unconfigured_sends_nothing(
    add_node: Callable[..., Any], spin_until: Callable[..., bool], tmp_path: Path
) -> None:
    bridge = add_node(BridgeNode, key_file=key_file(tmp_path, KEY), bind_port=0, autostart=False)
    m = Manager(add_node("manager"), spin_until)
    assert m.transition(Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
    assert bridge.lifecycle_state == "finalized" and not bridge.configured


# -- msbs run --rig ---------------------------------------------------------------------------
@pytest.mark.slow
def test_msbs_run_reports_a_failed_configure_with_its_reason(tmp_path: Path) -> None:
    """`msbs run --rig` drives the bridge's transitions; with no rig listening its
    configure fails: exit 2 (refused), the reason in the summary."""
    key = key_file(tmp_path, KEY)
    rig_port = free_udp_port()
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "msbs_bringup.cli",
            "run",
            "--rig",
            f"127.0.0.1:{rig_port}",
            "--lockstep",
            "--duration",
            "0.5",
            "--json",
            "--quiet",
            "--set",
            f"key_file={key}",
            "--set",
            f"bind_port={free_udp_port()}",
            "--set",
            "handshake_timeout=1",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    assert proc.returncode == 2, proc.stderr[-3000:]
    s = json.loads(proc.stdout)
    assert s["lifecycle"]["failed"] == "configure", s["lifecycle"]
    reason = s["lifecycle"]["reason"]
    assert reason.startswith("configure failed: no handshake with the rig within 1 s: nothing")
    assert f"127.0.0.1:{rig_port}" in reason
    assert s["failure"] == f"hardware bridge (/plant): {reason}"
    assert f"msbs run: hardware bridge (/plant): {reason}" in proc.stderr
