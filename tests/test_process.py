"""Real-time set-up of a node process (msbs_graph.process, msbs_graph.parameters): the
`thread_priority`, `lock_memory` and `cpu_dma_latency` node parameters (checked at
start-up, read-only, reported), configure_process taking the highest priority and the
lowest latency asked for, and LoopNode.periodic as a Ticker under spin_nodes.

The scheduling calls themselves are replaced by fakes: the pytest process keeps normal
scheduling (tests/test_realtime.py runs the real ones in child processes).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import pytest
import rclpy  # noqa: F401 - the node tests need it; a missing rclpy fails, never skips
from rclpy.parameter import Parameter

import msbs_graph as graph
from msbs_core import realtime, timing, topics
from msbs_core.params import ParamError

# -------------------------------------------------- thread_priority and lock_memory

def _loop_node_classes() -> dict[str, type]:
    from msbs_bringup.node_registry import node_classes
    from msbs_rig.bridge_node import BridgeNode

    return {**node_classes(), "hardware_bridge": BridgeNode}


@pytest.mark.parametrize("name", ["plant", "ccd_sensor", "disturbance_estimator",
                                  "controller", "hardware_bridge"])
@pytest.mark.parametrize("param,value,kind", [
    ("thread_priority", 100, "range"), ("thread_priority", -1, "range"),
    ("thread_priority", 5.5, "type"), ("lock_memory", "yes", "type")])
def test_a_bad_thread_priority_or_lock_memory_is_refused_at_start_up(
        ros_context: Any, name: str, param: str, value: object, kind: str) -> None:
    cls = _loop_node_classes()[name]
    with pytest.raises(ParamError) as info:
        cls(context=ros_context, parameter_overrides=graph.overrides(
            {"preset": "paper-sim", param: value}))
    text = str(info.value)
    assert text.startswith(f"{param}:"), text
    if kind == "range":
        assert "out of range" in text and "[0, 99]" in text
    else:
        assert "wrong type" in text


@pytest.mark.parametrize("name", ["plant", "ccd_sensor", "disturbance_estimator",
                                  "controller"])
def test_thread_priority_and_lock_memory_are_read_only_and_reported(
        ros_context: Any, make_node: Callable[..., Any], spin_until: Callable[..., bool],
        name: str) -> None:
    from diagnostic_msgs.msg import DiagnosticArray

    cls = _loop_node_classes()[name]
    node = cls(context=ros_context, parameter_overrides=graph.overrides(
        {"preset": "paper-sim", "thread_priority": 0, "lock_memory": False}))
    try:
        assert node.values["thread_priority"] == 0 and node.values["lock_memory"] is False
        d = node.describe_parameter("thread_priority")
        assert d.read_only and d.integer_range[0].from_value == 0 \
            and d.integer_range[0].to_value == 99
        assert node.describe_parameter("lock_memory").read_only
        for p, v in (("thread_priority", 10), ("lock_memory", True)):
            r = node.set_parameters([Parameter(p, value=v)])[0]
            assert not r.successful and "read-only" in r.reason.lower(), (p, r.reason)
        assert node.values["thread_priority"] == 0 and node.values["lock_memory"] is False

        got: list[dict[str, str]] = []
        make_node("diag_listener").create_subscription(
            DiagnosticArray, topics.DIAGNOSTICS,
            lambda m: got.extend({kv.key: kv.value for kv in s.values}
                                 for s in m.status if s.name == name), 10)
        graph.configure_process([node])  # priority 0, no locking: nothing to change
        assert node.scheduling == "other"
        deadline = time.monotonic() + 10.0
        while not got:
            assert time.monotonic() < deadline, "no diagnostics"
            node._diagnose()
            spin_until(lambda: bool(got), 0.5)
        assert got[-1]["scheduling"] == "other"
        assert realtime.scheduling() == ("other", 0)  # the pytest process is untouched
    finally:
        node.destroy_node()


def test_configure_process_takes_the_highest_priority_and_any_lock_memory(
        ros_context: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    from msbs_controller.controller_node import ControllerNode
    from msbs_estimator.estimator_node import EstimatorNode

    calls: list[tuple[str, object]] = []
    monkeypatch.setattr(realtime, "lock_memory", lambda: calls.append(("lock", None)))
    monkeypatch.setattr(realtime, "set_fifo_priority",
                        lambda p: calls.append(("fifo", p)))
    monkeypatch.setattr(realtime, "scheduling", lambda: ("fifo", 30))
    est = EstimatorNode(context=ros_context, parameter_overrides=graph.overrides(
        {"thread_priority": 10, "lock_memory": True}))
    ctl = ControllerNode(context=ros_context, parameter_overrides=graph.overrides(
        {"thread_priority": 30}))
    try:
        graph.configure_process([est, ctl])
        assert calls == [("lock", None), ("fifo", 30)]
        assert est.scheduling == ctl.scheduling == "fifo 30"

        # Refused: a warning naming the reason, and the nodes report normal scheduling.
        calls.clear()
        warnings: list[str] = []
        monkeypatch.setattr(realtime, "set_fifo_priority",
                            lambda p: f"SCHED_FIFO priority {p} refused (test)")
        monkeypatch.setattr(realtime, "lock_memory", lambda: "mlockall refused (test)")
        monkeypatch.setattr(realtime, "scheduling", lambda: ("other", 0))
        monkeypatch.setattr(est.get_logger(), "warning", warnings.append)
        graph.configure_process([est, ctl])
        assert warnings == ["mlockall refused (test)",
                            "SCHED_FIFO priority 30 refused (test): running with normal "
                            "scheduling"]
        assert est.scheduling == ctl.scheduling == "other"
    finally:
        est.destroy_node()
        ctl.destroy_node()


def test_configure_process_holds_the_lowest_cpu_latency_asked_for(
        ros_context: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    from msbs_controller.controller_node import ControllerNode
    from msbs_estimator.estimator_node import EstimatorNode

    held: list[int] = []
    monkeypatch.setattr(realtime, "hold_cpu_latency", lambda us: held.append(us))
    est = EstimatorNode(context=ros_context, parameter_overrides=graph.overrides(
        {"cpu_dma_latency": 50}))
    ctl = ControllerNode(context=ros_context, parameter_overrides=graph.overrides(
        {"cpu_dma_latency": 0}))
    try:
        graph.configure_process([est, ctl])
        assert held == [0] and est.cpu_latency == ctl.cpu_latency == "0 us"
        held.clear()
        graph.configure_process([est])
        assert held == [50] and est.cpu_latency == "50 us"
        warnings: list[str] = []
        monkeypatch.setattr(realtime, "hold_cpu_latency", lambda us: "refused (test)")
        monkeypatch.setattr(est.get_logger(), "warning", warnings.append)
        graph.configure_process([est])
        assert warnings == ["refused (test)"] and est.cpu_latency == "system"
    finally:
        est.destroy_node()
        ctl.destroy_node()


def test_cpu_dma_latency_default_leaves_the_system_alone_and_range_is_checked(
        ros_context: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    from msbs_plant.ccd_node import CcdNode

    called: list[int] = []
    monkeypatch.setattr(realtime, "hold_cpu_latency", lambda us: called.append(us))
    node = CcdNode(context=ros_context)
    try:
        assert node.values["cpu_dma_latency"] == -1
        graph.configure_process([node])
        assert called == [] and node.cpu_latency == "system"
    finally:
        node.destroy_node()
    with pytest.raises(ParamError, match="cpu_dma_latency"):
        CcdNode(context=ros_context, parameter_overrides=graph.overrides(
            {"cpu_dma_latency": -2}))


def test_loop_node_periodic_is_a_ticker_under_spin_nodes_else_a_ros_timer(
        ros_context: Any) -> None:
    from msbs_plant.ccd_node import CcdNode

    node = CcdNode(context=ros_context)
    try:
        timer = node.periodic(0.001, lambda: None)
        assert not isinstance(timer, timing.Ticker) and hasattr(timer, "cancel")
        node.tickers = []
        ticker = node.periodic(0.001, lambda: None)
        assert isinstance(ticker, timing.Ticker) and node.tickers == [ticker]
        node.destroy_timer(timer)
    finally:
        node.destroy_node()
