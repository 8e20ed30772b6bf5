"""msbs_graph.coil_intake: the plant side's command intake around a CoilGuard (one coil
and ten): the bound writer's commands pass, others are refused and noted once per writer,
a non-finite voltage becomes 0 V (counted), every latch change is noted and published on
the safety topic, and ~/estop and ~/rearm latch and clear it as the guard allows; `drain`
offers every polled command and times the bound writer's answers into the loop latency."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from std_srvs.srv import Trigger

from msbs.runtime.coil_guard import STATUS_ESTOP, CoilGuard, GuardSettings
from msbs.runtime.timing import Latency
from msbs_graph.coil_intake import CoilIntake
from msbs_graph.safety import safety_qos
from msbs_interfaces.msg import SafetyState

CTL = "/controller#100-aaaa"
OTHER = "/controller#200-bbbb"


@dataclass
class Command:
    """The fields of a command wire record the intake reads."""

    sample_index: int
    frame_id: str = CTL
    status: int = 0
    safe_output: bool = False
    voltage: float = 0.0


class _Node:
    """What the intake uses of a LoopNode: a real rclpy node's publisher and services,
    and its notes (kept)."""

    def __init__(self, node: Any) -> None:
        self.ros = node
        self.notes: list[tuple[str, object, str]] = []

    def create_publisher(self, *args: Any, **kwargs: Any) -> Any:
        return self.ros.create_publisher(*args, **kwargs)

    def create_service(self, *args: Any, **kwargs: Any) -> Any:
        return self.ros.create_service(*args, **kwargs)

    def note(self, key: str, value: object, text: str, *level: object) -> bool:
        self.notes.append((key, value, text))
        return True

    def texts(self, key: str) -> list[str]:
        return [t for k, _, t in self.notes if k == key]


def _settings(**overrides: object) -> GuardSettings:
    return GuardSettings.from_table("paper-sim", overrides)


def _intake(make_node: Callable[..., Any], name: str, guard: Any, topic: str) -> Any:
    node = _Node(make_node(name))
    stamp = (7, 500)
    return CoilIntake(node, guard, lambda: 42, lambda: stamp, topic=topic), node


def test_one_coil_binds_refuses_replaces_and_latches(
    make_node: Callable[..., Any], spin_until: Callable[..., bool]
) -> None:
    topic = "/test/coil_intake/safety"
    intake, node = _intake(make_node, "coil_intake_one", CoilGuard(_settings()), topic)
    seen: list[Any] = []
    node.ros.create_subscription(SafetyState, topic, seen.append, safety_qos())
    assert spin_until(lambda: len(seen) >= 1)  # the latch's first state (TRANSIENT_LOCAL)
    assert not seen[0].estopped and (seen[0].header.stamp.sec, seen[0].header.stamp.nanosec) == (
        7,
        500,
    )
    assert intake.offer(Command(0), 2.5, seq=1)
    assert intake.voltage(0) == 2.5
    assert node.texts("bound") == [f"only {CTL} drives the coil"]
    # A second writer: refused (noted per writer), never applied; its gap counted unseen.
    assert not intake.offer(Command(1, frame_id=OTHER), 9.0, seq=3)
    assert intake.guard.refused_commands == 1 and intake.guard.unseen_by[OTHER] == 2
    assert "it never reaches the coil" in node.texts("refused")[0]
    # A non-finite voltage: 0 V instead, counted.
    assert intake.offer(Command(1), float("nan"), seq=2)
    assert intake.voltage(1) == 0.0 and intake.bad_commands == 1
    assert "at step 1" in node.texts("bad_command")[0]
    # The controller's own e-stop: latched, noted and published.
    assert intake.offer(Command(2, status=STATUS_ESTOP), 1.0, seq=3)
    assert intake.guard.estopped and intake.voltage(2) == 0.0
    assert node.texts("estop")[-1].startswith("e-stop latched at step 42 (the controller's")
    assert spin_until(lambda: seen[-1].estopped)
    assert seen[-1].reason == "the controller's e-stop"
    # ~/rearm: allowed (the bound controller answers), noted and published clear.
    r = intake.on_rearm(Trigger.Request(), Trigger.Response())
    assert r.success and r.message.endswith("the next command drives the coil")
    assert node.texts("estop")[-1] == "re-armed at step 42: commands pass again"
    assert spin_until(lambda: not seen[-1].estopped)


def test_ten_coils_zero_only_the_non_finite_and_the_watchdog_latch_is_noted(
    make_node: Callable[..., Any],
) -> None:
    guard = CoilGuard(_settings(command_hold=0.001, safe_ramp=0.0), np.zeros(10))
    intake, node = _intake(make_node, "coil_intake_ten", guard, "/test/coil_intake/safety10")
    u = np.arange(1.0, 11.0)
    u[3] = np.inf
    assert intake.offer(Command(0), u)
    applied = intake.voltage(0)
    assert applied[3] == 0.0 and applied[[0, 1, 2, 4]].tolist() == [1.0, 2.0, 3.0, 5.0]
    assert intake.bad_commands == 1 and u[3] == np.inf  # the caller's array is left alone
    # No command for command_hold (2 steps), then the ramp of 0 s: latched, noted.
    assert [intake.voltage(k).sum() for k in (1, 2)] == [applied.sum()] * 2
    assert intake.voltage(3).tolist() == [0.0] * 10 and guard.estopped
    assert "command watchdog" in node.texts("estop")[-1]
    assert node.texts("estop")[-1].endswith("0 V on the coils until /plant/rearm")


def test_the_estop_service_latches_and_rearm_needs_an_answering_controller(
    make_node: Callable[..., Any],
) -> None:
    intake, node = _intake(
        make_node, "coil_intake_srv", CoilGuard(_settings()), "/test/coil_intake/safety_srv"
    )
    r = intake.on_rearm(Trigger.Request(), Trigger.Response())
    assert r.success and r.message == "not e-stopped; nothing to re-arm"
    r = intake.on_estop(Trigger.Request(), Trigger.Response())
    assert (
        r.success and r.message == "e-stop latched (~/estop service): 0 V on the coil until ~/rearm"
    )
    assert intake.guard.estopped and intake.safety.published == 2
    # Again: the first reason is kept, nothing new published or noted.
    intake.on_estop(Trigger.Request(), Trigger.Response())
    assert len(node.texts("estop")) == 1 and intake.safety.published == 2
    r = intake.on_rearm(Trigger.Request(), Trigger.Response())
    assert not r.success and "no controller has sent a command yet" in r.message
    assert intake.guard.estopped and node.texts("rearm_refused") == [r.message]
    # A command of the bound writer while latched is held, never applied.
    assert intake.offer(Command(5), 4.0) and intake.voltage(5) == 0.0
    assert intake.guard.held_commands == 1


class _Polled:
    """What `drain` uses of a Polled input: take() the oldest message not taken, with its
    reception time and DDS sequence number."""

    def __init__(self, messages: list[tuple[Any, int, int | None]]) -> None:
        self.messages = messages
        self.received_ns = 0
        self.received_seq: int | None = None

    def take(self) -> Any:
        if not self.messages:
            return None
        m, self.received_ns, self.received_seq = self.messages.pop(0)
        return m


@dataclass
class _Command6(Command):
    """A record whose voltages sit elsewhere (the 6-DOF plant's `voltage_of`)."""

    volts: tuple[float, ...] = (0.0,) * 10


def test_drain_offers_every_command_and_times_those_of_the_bound_writer(
    make_node: Callable[..., Any],
) -> None:
    intake, node = _intake(
        make_node, "coil_intake_drain", CoilGuard(_settings()), "/test/coil_intake/drain"
    )
    sent_ns = [0] * 4  # a ring of 4: step j published at 1000 j ns
    for j in range(4, 8):
        sent_ns[j % 4] = 1000 * j
    latency = Latency()
    # The bound writer's command for step 6, a second writer's newer one, then the bound
    # writer's for step 7 and one for step 2 (beyond the ring: offered, not timed).
    polled = _Polled(
        [
            (Command(6), 6400, 1),
            (Command(7, frame_id=OTHER), 7100, 1),
            (Command(2), 7200, 2),
            (Command(7), 7300, 3),
        ]
    )
    assert intake.drain(polled, 7, sent_ns, latency)
    assert not polled.messages  # every command was taken
    g = intake.guard
    assert g.refused_commands == 1 and g.cmd_k == 7  # the second writer never hides it
    assert latency.n == 2 and latency.max_ns == 400  # 6400 - 6000 and 7300 - 7000
    # The next tick with nothing new: the command of step 8 has not arrived (late).
    notes = len(node.notes)
    assert not intake.drain(polled, 8, sent_ns, latency)
    assert latency.n == 2 and len(node.notes) == notes  # nothing timed, nothing logged


def test_drain_takes_the_voltage_where_voltage_of_says(make_node: Callable[..., Any]) -> None:
    node = _Node(make_node("coil_intake_drain10"))
    guard = CoilGuard(_settings(), np.zeros(10))
    intake = CoilIntake(
        node,
        guard,
        lambda: 3,
        lambda: (0, 0),
        topic="/test/coil_intake/drain10",
        voltage_of=lambda m: np.array(m.volts),
    )
    volts = tuple(float(c) for c in range(10))
    polled = _Polled([(_Command6(3, volts=volts), 10, None)])
    assert intake.drain(polled, 3, [0] * 16, Latency())
    assert intake.voltage(3).tolist() == list(volts)
