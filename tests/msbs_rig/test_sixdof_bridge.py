"""sixdof_hardware_bridge against the 6-DOF rig emulator (protocol version 4, ten coils),
judged by the voltages the emulator applied to its plant: the bound controller's ten
voltages reach the coils as sent, ~/estop latches all ten at 0 V on the rig and ~/rearm
clears it, the bridge's coil guard lands the coils (held, ramped as one, latched) when
the controller stops, and a rig of another protocol version or coil count is refused by
name.

In-process on the conftest's private ROS domain: the emulator in a thread at 200 Hz (so
the in-process bridge and controller keep up beside its 6-DOF model), the bridge (with
its reader thread) on the test's EventsExecutor, and a plain node standing in for the
controller that answers each sample with a pattern of ten voltages. Real time, so each
test is retried when the host stalled (tests/host_witness.py); each attempt removes its
nodes (a second `plant` would answer the services).
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import pytest
from bridge_harness import (
    Applied6,
    add_node_fixture,  # noqa: F401 - the fixtures add_node, executor, spin_until
    executor_fixture,  # noqa: F401
    spin_until_fixture,  # noqa: F401
    write_key,
)
from host_witness import retried_on_host_stall
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rig_doubles import KEY
from trigger_call import call_trigger

from msbs.runtime.coil_guard import writer_identity
from msbs.topics import SIXDOF_COMMAND, SIXDOF_CURRENT, SIXDOF_POSE
from msbs_graph.loop_node import ERROR
from msbs_graph.safety import SIXDOF_SAFETY, safety_qos
from msbs_interfaces.msg import CoilCommands, CoilCurrents, PoseMeasurement, SafetyState
from msbs_rig import protocol as rp
from msbs_rig import protocol_dof6 as p6
from msbs_rig.emulator import EmulatorConfig, RigEmulator
from msbs_rig.emulator_dof6 import Emulator6Config, RigEmulator6
from msbs_rig.sixdof_bridge_node import SixDofBridgeNode

PERIOD = 0.005  # [s] the rig's and the bridge's T_s in these tests (200 Hz)
KEY_FILE = ""  # set by the key_file fixture


@pytest.fixture(autouse=True, scope="module")
def key_file(tmp_path_factory: pytest.TempPathFactory) -> str:
    global KEY_FILE
    KEY_FILE = write_key(tmp_path_factory)
    return KEY_FILE


@contextmanager
def running(emu: Any, duration: float) -> Iterator[threading.Thread]:
    """`emu.run(duration)` in a thread; stopped, joined and closed after."""
    t = threading.Thread(target=emu.run, kwargs={"duration": duration}, daemon=True)
    t.start()
    try:
        yield t
    finally:
        emu.stop()
        t.join(10)
        emu.close()


def pattern(k: int) -> tuple[float, ...]:
    """The stand-in controller's ten voltages for sample k: each coil its own, changing
    with k (so a held, a late or a mixed-up command shows), within u_max."""
    return tuple(0.5 * (j + 1) - 3.0 + 0.002 * k for j in range(p6.COILS))


class Controller:
    """A plain node standing in for the controller: answers each sample (pose and currents
    of one step) with `pattern`'s ten voltages, as the bound `/controller` (its identity),
    until `stop_at` steps. (The 6-DOF controller does not hold the rod at the 200 Hz of
    these tests; what is judged is what reaches the coils.)"""

    def __init__(self, node: Any, stop_at: int | None = None):
        self.me = writer_identity("/controller")
        self.stop_at = stop_at
        self.sent: dict[int, tuple[float, ...]] = {}
        self.currents: dict[int, set[str]] = {}
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE
        )
        self.pub = node.create_publisher(CoilCommands, SIXDOF_COMMAND, 10)
        node.create_subscription(CoilCurrents, SIXDOF_CURRENT, self._on_currents, qos)
        node.create_subscription(PoseMeasurement, SIXDOF_POSE, self._on_pose, qos)

    def _on_currents(self, m: CoilCurrents) -> None:
        self._both(m.sample_index, "currents")

    def _on_pose(self, m: PoseMeasurement) -> None:
        self._both(m.sample_index, "pose")

    def _both(self, k: int, what: str) -> None:
        """Answer step k once both its messages came (the two topics in either order)."""
        got = self.currents.setdefault(k, set())
        got.add(what)
        if len(got) < 2 or k in self.sent or (self.stop_at is not None and k >= self.stop_at):
            return
        del self.currents[k]
        u = pattern(k)
        msg = CoilCommands(sample_index=k)
        msg.header.frame_id = self.me
        msg.voltage = list(u)
        self.sent[k] = u
        self.pub.publish(msg)


def rig6(**kw: Any) -> tuple[RigEmulator6, list[str]]:
    lines: list[str] = []
    kw.setdefault("command_hold", 0.5)  # the rig's own watchdog: after the bridge's
    kw.setdefault("safe_ramp", 0.2)
    cfg = Emulator6Config(port=0, host_port=9, key=KEY, overrides={"control_period": PERIOD}, **kw)
    return RigEmulator6(cfg, log=lines.append), lines


@pytest.fixture(name="nodes")
def nodes_fixture(add_node: Callable[..., Any]) -> Iterator[Callable[..., Any]]:
    """add_node, and every node it made removed when the attempt ends (`nodes.clear()`:
    a retried attempt starts with none of the last one's)."""
    made: list[Any] = []

    def factory(*args: Any, **kw: Any) -> Any:
        node = add_node(*args, **kw)
        made.append(node)
        return node

    def clear() -> None:
        while made:
            add_node.remove(made.pop())

    factory.clear = clear  # type: ignore[attr-defined]
    yield factory
    clear()


def bridge_for(add_node: Callable[..., Any], port: int, **params: object) -> SixDofBridgeNode:
    """The bridge, autostarted (configure and activate without waiting for a rig)."""
    node: SixDofBridgeNode = add_node(
        SixDofBridgeNode,
        key_file=KEY_FILE,
        bind_port=0,
        rig_port=port,
        control_period=PERIOD,
        sample_timeout=0.5,
        **params,
    )
    return node


@retried_on_host_stall()
def test_the_controllers_ten_voltages_reach_the_coils_as_sent(
    nodes: Callable[..., Any], spin_until: Callable[..., bool]
) -> None:
    nodes.clear()  # type: ignore[attr-defined]
    add_node = nodes
    emu, lines = rig6(mode="realtime")
    applied = Applied6(emu)
    # A late command is held (up to 1 s: this process's stalls), never landed here.
    bridge = bridge_for(add_node, emu.address[1], command_hold=1.0)
    emu.set_host(*bridge.link.address)
    ctl = Controller(add_node("controller"))
    assert spin_until(lambda: bridge.pose_out.pub.get_subscription_count() >= 1, 5.0)
    with running(emu, 2.0) as t:
        assert spin_until(lambda: not t.is_alive(), 60.0), lines
    um = emu.u_max
    step_of = {tuple(min(max(v, -um), um) for v in u): j for j, u in ctl.sent.items()}
    applied_steps = [k for k in sorted(applied.by_step) if any(applied.by_step[k])]
    order = [step_of[applied.by_step[k]] for k in applied_steps]  # KeyError: not sent
    # Fresh: period k held the answer to k-1; else a late one was held (the newest in).
    fresh = sum(1 for k, j in zip(applied_steps, order, strict=True) if j == k - 1)
    assert len(ctl.sent) > 300, (len(ctl.sent), lines)
    assert order == sorted(order)  # in the controller's order, each one as it was sent
    assert len(set(order)) > 0.3 * len(ctl.sent), (len(set(order)), len(ctl.sent), lines)
    assert emu.counters.watchdog_trips == 0 and not emu.estop
    assert bridge.guard.bound.startswith("/controller#") and not bridge.link.estopped
    assert bridge.link.consistent() and bridge.forwarded > 300
    print(
        f"\n{len(ctl.sent)} commands sent, {len(set(order))} reached the coils, {fresh}"
        f" periods fresh; rig overruns {emu.counters.overruns}"
    )


@retried_on_host_stall()
def test_estop_latches_all_ten_coils_on_the_rig_and_rearm_is_refused_while_out_of_gap(
    nodes: Callable[..., Any], spin_until: Callable[..., bool]
) -> None:
    nodes.clear()  # type: ignore[attr-defined]
    add_node = nodes
    """~/estop: 0 V with ESTOP on all ten at once, the rig latched, /msbs/sixdof/safety
    says so; ~/rearm is refused naming why (the pattern's voltages do not hold the rod:
    it rests out of the gap), and the latch holds."""
    emu, lines = rig6(mode="realtime")
    applied = Applied6(emu)
    bridge = bridge_for(add_node, emu.address[1], command_hold=1.0)
    emu.set_host(*bridge.link.address)
    node = add_node("controller")
    ctl = Controller(node)
    latches: list[SafetyState] = []
    node.create_subscription(SafetyState, SIXDOF_SAFETY, latches.append, safety_qos())
    assert spin_until(lambda: bridge.pose_out.pub.get_subscription_count() >= 1, 5.0)
    with running(emu, 30.0):
        assert spin_until(lambda: len(ctl.sent) > 100, 20.0), lines
        assert any(any(u) for u in applied.by_step.values())  # driven before
        r = call_trigger(node, spin_until, "/plant/estop")
        assert r.success and "e-stop latched" in r.message
        assert spin_until(lambda: emu.estop, 5.0), lines
        k_latched = emu.plant.k
        assert spin_until(lambda: any(s.estopped for s in latches), 5.0)
        r = call_trigger(node, spin_until, "/plant/rearm")
        assert not r.success and "out of the gap" in r.message, r.message
        assert spin_until(lambda: emu.plant.k > k_latched + 50, 10.0)
        assert emu.estop and bridge.link.estopped and bridge.guard.estopped
    latched = [applied.by_step[k] for k in range(k_latched + 1, k_latched + 50)]
    assert all(u == (0.0,) * p6.COILS for u in latched)
    assert latches[-1].estopped and latches[-1].reason == bridge.link.estop_reason
    assert emu.guard.estop_reason == "the host's ESTOP"


@retried_on_host_stall()
def test_the_guard_lands_all_ten_coils_when_the_controller_stops(
    nodes: Callable[..., Any], spin_until: Callable[..., bool]
) -> None:
    nodes.clear()  # type: ignore[attr-defined]
    add_node = nodes
    hold, ramp = 0.05, 0.1  # 10 and 20 periods
    emu, lines = rig6(mode="realtime")
    applied = Applied6(emu)
    bridge = bridge_for(add_node, emu.address[1], command_hold=hold, safe_ramp=ramp)
    emu.set_host(*bridge.link.address)
    stop_at = 200
    ctl = Controller(add_node("controller"), stop_at=stop_at)
    assert spin_until(lambda: bridge.pose_out.pub.get_subscription_count() >= 1, 5.0)
    with running(emu, 30.0):
        assert spin_until(lambda: bridge.guard.estopped and emu.estop, 20.0), lines
        k_end = emu.plant.k
        assert spin_until(lambda: emu.plant.k > k_end + 20, 10.0)
    assert "command watchdog" in bridge.guard.estop_reason
    assert emu.counters.watchdog_trips == 0  # the bridge answered: the rig's never tripped
    um = emu.u_max
    sent = {tuple(min(max(v, -um), um) for v in u) for u in ctl.sent.values()}
    steps = sorted(applied.by_step)
    # The last period a command of the controller's reached the coils (held or fresh):
    # after it, the guard's ramp, then 0 V (a stall of this process before stop_at lands
    # the coils the same way, earlier).
    last = max(k for k in steps if applied.by_step[k] in sent)
    held = applied.by_step[last]
    after = [applied.by_step[k] for k in steps if k > last]
    # Held (the last command), then the ramp (one factor on all ten), then 0 V, latched.
    ratios = [
        {round(a / b, 6) for a, b in zip(u, held, strict=True) if abs(b) > 1e-3} for u in after
    ]
    ramping = [r.pop() for r in ratios if len(r) == 1 and 0.0 < next(iter(r)) < 1.0]
    assert len(ramping) >= 5, (ratios[:40], lines)
    assert ramping == sorted(ramping, reverse=True)
    assert all(u == (0.0,) * p6.COILS for u in after[-20:])
    zero_from = next(j for j, u in enumerate(after) if u == (0.0,) * p6.COILS)
    assert zero_from * PERIOD <= ramp + 0.05, zero_from  # the ramp's length, then 0 V
    assert len(ctl.sent) >= 10, len(ctl.sent)


@pytest.mark.parametrize("peer", ["version3", "one_coil"])
def test_a_rig_of_another_version_or_coil_count_is_refused_by_name(
    peer: str, nodes: Callable[..., Any], spin_until: Callable[..., bool]
) -> None:
    nodes.clear()  # type: ignore[attr-defined]
    add_node = nodes
    bridge: SixDofBridgeNode
    if peer == "version3":  # the x-axis rig: protocol version 3, one coil
        emu: Any = RigEmulator(
            EmulatorConfig(port=0, host_port=9, key=KEY, mode="lockstep", hello_interval=0.1),
            log=lambda line: None,
        )
        bridge = bridge_for(add_node, emu.address[1])
        emu.set_host(*bridge.link.address)
        with running(emu, 30.0):
            assert spin_until(lambda: bridge.link.counters["peer_version"] >= 2, 10.0)
        words = ("protocol version 3", "version 4")
    else:  # a version 4 rig of one coil: a bare endpoint sending its HELLOs
        ep = p6.Endpoint6(rp.Keys(KEY), rp.ROLE_RIG, (p6.Command6,), 8000.0, coils=1)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        try:
            bridge = bridge_for(add_node, sock.getsockname()[1])

            def hello() -> bool:
                h = ep.hello(0, round(PERIOD * 1e9), 1000, 110.0, 20.0, 0.0, 0.24)
                sock.sendto(ep.encode_next(h)[1], bridge.link.address)
                return bridge.link.counters["wrong_coils"] >= 2

            assert spin_until(hello, 10.0)
        finally:
            sock.close()
        words = ("1 coil(s)", "this side 10")
    link = bridge.link
    assert not link.bound and bridge.forwarded == 0
    level, message, fields = bridge.report()
    assert level == ERROR and "refused" in message, message
    assert all(w in message for w in words), message
    assert all(w in str(fields["refusal"]) for w in words)
    assert all(w in bridge._no_rig(link) for w in words)
    assert link.consistent()
