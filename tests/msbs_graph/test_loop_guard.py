"""msbs_graph.loop_guard: the whole-loop check's wiring (start-up refusal, a peer's
report making the loop unsafe or the newcomer refuse, a change checked and published),
on a bare node standing in for the estimator or controller node."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from types import SimpleNamespace
from typing import Any

import pytest
from rclpy.node import Node

from msbs.control.params import CONTROLLER_PARAMS
from msbs.estimation.params import ESTIMATOR_PARAMS
from msbs.loop import check as loop_check
from msbs.params import LOOP_PARAMS, ParamError, ParamTable, Value
from msbs_graph.loop_guard import WholeLoopGuard
from msbs_graph.loop_values import LoopValues
from msbs_graph.notes import ERROR, OK

CONTROLLER_TABLE = ParamTable.union(LOOP_PARAMS, CONTROLLER_PARAMS)


class StandIn(Node):
    """What WholeLoopGuard uses of a loop node: params.preset, values, note, refuse."""

    def __init__(self, context: Any, **values: Value) -> None:
        super().__init__("guard_stand_in", context=context)
        self.params = SimpleNamespace(preset="paper-sim")
        self.values: dict[str, Value] = {**CONTROLLER_TABLE.defaults("paper-sim"), **values}
        self.noted: list[tuple[str, object, str, bytes]] = []
        self.refusals: list[str] = []

    def note(self, key: str, value: object, text: str, level: bytes = OK) -> bool:
        self.noted.append((key, value, text, level))
        return True

    def refuse(self, reason: str) -> None:
        self.refusals.append(reason)


@pytest.fixture
def stand_in(ros_context: Any, ros_executor: Any) -> Iterator[Callable[..., StandIn]]:
    made: list[Node] = []

    def build(**values: Value) -> StandIn:
        node = StandIn(ros_context, **values)
        made.append(node)
        ros_executor.add_node(node)
        return node

    yield build
    for n in made:
        ros_executor.remove_node(n)
        n.destroy_node()


def _estimator_values(**over: Value) -> dict[str, Value]:
    return {**ParamTable.union(LOOP_PARAMS, ESTIMATOR_PARAMS).defaults("paper-sim"), **over}


def test_start_up_values_that_fail_alone_are_refused_by_name(
    stand_in: Callable[..., StandIn],
) -> None:
    # The gap ends at 0.24 m: a target there puts half the rod outside it.
    with pytest.raises(ParamError, match="start-up parameters refused: .*target"):
        WholeLoopGuard(stand_in(target=0.2399), loop_check.CONTROLLER)


def test_changes_are_checked_only_for_loop_parameters(stand_in: Callable[..., StandIn]) -> None:
    node = stand_in()
    guard = WholeLoopGuard(node, loop_check.CONTROLLER, unsafe="no estimate is used")
    assert guard.check({**node.values, "target": 0.2399}, {"target"}) is not None
    assert guard.check({**node.values}, {"executor"}) is None  # not a loop parameter
    assert guard.fields() == {"loop_check": guard.guard.state}


def _peer(node: Node, values: dict[str, Value]) -> LoopValues:
    peer = LoopValues(node, loop_check.ESTIMATOR, None)
    peer.publish(values)
    return peer


def test_a_later_peer_making_the_loop_unstable_is_noted_and_reported(
    stand_in: Callable[..., StandIn], make_node: Callable[..., Any], spin_until: Callable[..., bool]
) -> None:
    node = stand_in(compensation="voltage")
    guard = WholeLoopGuard(node, loop_check.CONTROLLER, unsafe="no estimate is used")
    assert not guard.passed and guard.failure() is None  # pending: the estimator unknown
    time.sleep(0.001)  # the peer starts after this node (its report's stamp orders them)
    _peer(make_node("guard_peer_late"), _estimator_values(turns=2000))
    assert spin_until(lambda: guard.guard.state == loop_check.UNSAFE)
    key, _value, text, level = node.noted[-1]
    assert key == "loop" and level == ERROR
    assert text.startswith("the whole loop fails its check with the values of")
    assert text.endswith("; no estimate is used") and "unstable" in text
    assert (guard.failure() or "").startswith("whole-loop check fails with the values of")
    assert node.refusals == [] and not guard.passed


def test_an_unconfirmed_newcomer_refuses_to_run(
    stand_in: Callable[..., StandIn], make_node: Callable[..., Any], spin_until: Callable[..., bool]
) -> None:
    peer = _peer(make_node("guard_peer_early"), _estimator_values(turns=2000))
    time.sleep(0.001)
    node = stand_in(compensation="voltage")
    WholeLoopGuard(node, loop_check.CONTROLLER)
    assert peer.started_ns < time.time_ns()
    assert spin_until(lambda: bool(node.refusals))
    assert node.refusals[0].startswith("start-up parameters: with the values of")


def test_a_passing_loop_is_noted_and_an_applied_change_published(
    stand_in: Callable[..., StandIn], make_node: Callable[..., Any], spin_until: Callable[..., bool]
) -> None:
    listener = make_node("guard_listener")
    reports: list[tuple[str, dict[str, Value]]] = []
    LoopValues(listener, loop_check.PLANT, lambda role, values, _t: reports.append((role, values)))
    node = stand_in(compensation="voltage")
    guard = WholeLoopGuard(node, loop_check.CONTROLLER)
    assert spin_until(lambda: any(r == loop_check.CONTROLLER for r, _ in reports))
    _peer(make_node("guard_peer_ok"), _estimator_values())
    assert spin_until(lambda: guard.passed)
    assert node.noted[-1][:2] == ("loop", loop_check.OK) and node.noted[-1][3] == OK
    node.values["k_c"] = float(node.values["k_c"]) * 0.5
    guard.applied(node.values)
    assert spin_until(lambda: reports[-1][1].get("k_c") == node.values["k_c"])
