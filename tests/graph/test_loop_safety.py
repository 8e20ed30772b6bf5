"""Issue 12, the nodes' side: the estimator and the controller together refuse a
parameter change or start-up values that make the loop unstable (the whole-loop check,
msbs.loop.check, tested alone in tests/msbs/test_loop_check.py), the LESO graph starts
clean, the estimator does not pair a position with a stale current, and a node process
with unstable start-up values exits 2. An integration test: it spins the estimator node
with the controller node."""

from __future__ import annotations

import math
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from msbs.control.params import CONTROLLER_PARAMS
from msbs.estimation.params import ESTIMATOR_PARAMS
from msbs.loop.check import ESTIMATOR
from msbs.loop.simulator import settings

# ------------------------------------------------------------------ nodes


def _spin_until(executor: Any, predicate: Callable[[], bool], timeout_s: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        executor.spin_once(timeout_sec=0.02)
    return True


@pytest.fixture
def nodes(ros_context: Any) -> Any:
    import msbs_graph as graph

    executor = graph.make_executor("events", ros_context)
    made: list[Any] = []

    def build(cls: Any, **params: object) -> Any:
        node = cls(
            context=ros_context,
            parameter_overrides=graph.overrides({"preset": "paper-sim", **params}),
        )
        executor.add_node(node)
        made.append(node)
        return node

    yield executor, build
    for n in made:
        executor.remove_node(n)
        n.destroy_node()
    executor.shutdown()


def test_the_estimator_refuses_changes_that_make_the_loop_unstable(nodes: Any) -> None:
    from rclpy.parameter import Parameter

    from msbs_controller.controller_node import ControllerNode
    from msbs_estimator.estimator_node import EstimatorNode

    executor, build = nodes
    est = build(EstimatorNode)
    ctl = build(ControllerNode, compensation="voltage")
    assert _spin_until(executor, lambda: est.guard.state == "ok" and ctl.guard.state == "ok")
    for name, value in (("turns", 2000), ("h", 0.01), ("mass", 0.01)):
        r = est.set_parameters([Parameter(name, value=value)])[0]
        assert not r.successful and "unstable" in r.reason, (name, r.reason)
        assert est.values[name] == ESTIMATOR_PARAMS[name].default_for("paper-sim")
    r = est.set_parameters([Parameter("r0", value=3000.0)])[0]
    assert r.successful, r.reason
    # ... and the controller checks its changes against the estimator's new r0.
    assert _spin_until(executor, lambda: ctl.guard.known[ESTIMATOR]["r0"] == 3000.0)


def test_an_estimator_started_with_unstable_values_refuses_to_run(nodes: Any) -> None:
    from msbs_controller.controller_node import ControllerNode
    from msbs_estimator.estimator_node import EstimatorNode

    executor, build = nodes
    ctl = build(ControllerNode, compensation="voltage")
    est = build(EstimatorNode, turns=2000)
    assert _spin_until(executor, lambda: est.refusal is not None), est.guard.state
    assert "unstable" in est.refusal and "1.2253" in est.refusal
    assert ctl.refusal is None  # the older node keeps running, without an estimate
    assert _spin_until(executor, lambda: ctl.guard.state == "unsafe")


def test_the_leso_graph_starts_without_an_instability_warning(nodes: Any) -> None:
    from msbs_controller.controller_node import ControllerNode
    from msbs_estimator.estimator_node import EstimatorNode

    executor, build = nodes
    leso = settings("paper-sim", "square", "leso")
    est = build(EstimatorNode, **{n: leso[n] for n in ("estimator", "leso_bandwidth")})
    ctl = build(ControllerNode, **{n: leso[n] for n in ("compensation", "k_c")})
    assert _spin_until(executor, lambda: ctl.guard.state == "ok" and est.guard.state == "ok")
    assert ctl.check_params(dict(ctl.values), set(CONTROLLER_PARAMS.names())) is None
    assert ctl.refusal is None and est.refusal is None


def test_the_estimator_does_not_pair_a_position_with_a_stale_current(nodes: Any) -> None:
    from rclpy.node import Node

    import msbs_graph as graph
    from msbs import topics
    from msbs_estimator.estimator_node import EstimatorNode
    from msbs_interfaces.msg import CoilCurrent, DisturbanceEstimate, PositionMeasurement

    executor, build = nodes
    # Two periods (the default is 40): the rule, not the default, is tested.
    est = build(EstimatorNode, stale_timeout=2.0)
    feeder = Node("estimator_feeder", context=est.context)
    executor.add_node(feeder)
    try:
        qos = graph.publisher_qos()
        pos_pub = feeder.create_publisher(PositionMeasurement, topics.POSITION, qos)
        cur_pub = feeder.create_publisher(CoilCurrent, topics.CURRENT, qos)
        got: list[Any] = []
        feeder.create_subscription(
            DisturbanceEstimate, topics.ESTIMATE, got.append, graph.input_qos(lockstep=True)
        )
        assert _spin_until(
            executor,
            lambda: (
                pos_pub.get_subscription_count() >= 1
                and cur_pub.get_subscription_count() >= 1
                and est.out.pub.get_subscription_count() >= 1
            ),
        )

        def position(k: int) -> Any:
            n = len(got)
            pos_pub.publish(PositionMeasurement(sample_index=k, position=0.12, valid=True))
            assert _spin_until(executor, lambda: any(e.sample_index == k for e in got[n:]))
            return next(e for e in got[n:] if e.sample_index == k)

        cur_pub.publish(CoilCurrent(sample_index=0, current=0.0, valid=True))
        _spin_until(executor, lambda: False, 0.05)
        assert position(0).valid and position(1).valid  # current 0 is one period old
        for k in range(2, 6):  # two periods and more: the estimate is invalid
            assert not position(k).valid, k
        assert est.stale_currents == 4
        # A restart of the indices is a resync: the estimator starts afresh.
        cur_pub.publish(CoilCurrent(sample_index=0, current=0.0, valid=True))
        _spin_until(executor, lambda: False, 0.05)
        assert position(0).valid and est.gate.counts["resyncs"] == 1
        n = len(got)
        pos_pub.publish(PositionMeasurement(sample_index=2**64 - 1, position=0.12, valid=True))
        _spin_until(executor, lambda: False, 0.2)
        assert not [e for e in got[n:] if e.sample_index == 2**64 - 1]
        assert est.gate.counts["rejected"] == 1
        assert position(1).valid  # not muted
        assert math.isfinite(est.est.disturbance)
        # The CCD's 30 after a second writer's 31: late (within 10 ms behind), no estimate
        # of it, and no restart (before: a backward jump, a resync).
        for k in range(2, 30):
            position(k)
        position(31)
        n = len(got)
        pos_pub.publish(PositionMeasurement(sample_index=30, position=0.12, valid=True))
        _spin_until(executor, lambda: False, 0.2)
        assert not [e for e in got[n:] if e.sample_index == 30]
        assert est.gate.counts["late"] == 1 and est.gate.counts["resyncs"] == 1
        assert est.report()[2]["late_samples"] == 1
    finally:
        executor.remove_node(feeder)
        feeder.destroy_node()


def test_a_node_with_unstable_start_up_values_exits_2(workspace: Path) -> None:
    path = workspace / "install" / "lib" / "msbs_controller" / "dfcf_controller"
    for arg, what in (
        ("k_d:=0.0", "unstable"),
        ("target:=0.2399", "target=0.2399"),
        ("u_max:=1000.0", "u_max"),
        ("stale_timeout:=1000.0", "stale_timeout"),
    ):
        proc = subprocess.run(
            [str(path), "--ros-args", "-p", arg], capture_output=True, text=True, timeout=60
        )
        assert proc.returncode == 2, (arg, proc.stderr)
        lines = [ln for ln in proc.stderr.splitlines() if what in ln]
        assert len(lines) == 1 and "Traceback" not in proc.stderr, (arg, proc.stderr)
