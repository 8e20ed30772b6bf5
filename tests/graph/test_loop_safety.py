"""Issue 12, controller and estimator side: one whole-loop check with the values every
node has (msbs.loop.check), its start-up rule, and the estimator's input
checks (stale current, sample index)."""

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
from msbs.loop import check as loop_check
from msbs.loop.check import CONTROLLER, ESTIMATOR, PLANT, LoopCheck, LoopGuard
from msbs.loop.simulator import settings
from msbs.params import LOOP_PARAMS, PLANT_PARAMS, ParamError


def values(preset: str, controller: str, table: Any, **over: object) -> dict[str, Any]:
    """A node's values: its table's names from `msbs sim`'s settings for that mode."""
    s = settings(preset, "square", controller, over)
    return {n: s[n] for n in table.names()}


# ------------------------------------------------------------------ pure: LoopCheck


@pytest.mark.parametrize(
    ("name", "value", "rho"), [("turns", 2000, 1.2253), ("h", 0.01, 1.0017), ("mass", 0.01, 1.0009)]
)
def test_the_estimators_own_values_enter_the_check(name: str, value: object, rho: float) -> None:
    # Issue 12: these estimator values were accepted; with the controller's and the
    # plant's values at the preset, the loop's spectral radius is above 1.
    lc = LoopCheck("paper-sim", ESTIMATOR)
    lc.update(CONTROLLER, values("paper-sim", "dfcf", CONTROLLER_PARAMS))
    est = values("paper-sim", "dfcf", ESTIMATOR_PARAMS)
    assert lc.check(est) is None
    reason = lc.check({**est, name: value})
    assert reason is not None and f"spectral radius {rho:.4f}" in reason


def test_nothing_is_judged_before_the_controller_reports() -> None:
    lc = LoopCheck("paper-sim", ESTIMATOR)
    assert not lc.complete({}) and lc.check({"turns": 2000, "control_period": 0.0005}) is None


def test_leso_is_checked_with_the_estimators_real_values() -> None:
    # `msbs run --controller leso`: the controller's k_c = 30 with current compensation
    # is unstable with the TD the old check assumed, stable with the LESO that runs.
    ctl = values("paper-sim", "leso", CONTROLLER_PARAMS)
    lc = LoopCheck("paper-sim", CONTROLLER)
    assert lc.check(ctl) is None  # the estimator unknown: no estimate is used (PID)
    lc.update(ESTIMATOR, values("paper-sim", "leso", ESTIMATOR_PARAMS))
    assert lc.complete(ctl) and lc.check(ctl) is None
    lc.update(ESTIMATOR, values("paper-sim", "dfcf", ESTIMATOR_PARAMS))  # a TD instead
    assert "unstable" in (lc.check(ctl) or "")


def test_the_plants_reported_physics_and_the_period_are_checked() -> None:
    ctl = values("paper-sim", "dfcf", CONTROLLER_PARAMS)
    lc = LoopCheck("paper-sim", CONTROLLER)
    lc.update(ESTIMATOR, values("paper-sim", "dfcf", ESTIMATOR_PARAMS))
    assert lc.check(ctl) is None
    lc.update(PLANT, values("paper-sim", "dfcf", PLANT_PARAMS, turns=2000))
    assert "unstable" in (lc.check(ctl) or "")
    lc.update(PLANT, values("paper-sim", "dfcf", PLANT_PARAMS, control_period=0.001))
    assert "different control periods" in (lc.check(ctl) or "")


def test_the_target_keeps_the_rod_between_the_coils() -> None:
    lc = LoopCheck("paper-sim", CONTROLLER)
    ctl = values("paper-sim", "pid", CONTROLLER_PARAMS)
    # The gap ends at 0.24 m; half the 0.096 m rod must stay inside it.
    for target, ok in (
        (0.2399, False),
        (0.193, False),
        (0.192, True),
        (0.048, True),
        (0.047, False),
    ):
        reason = lc.check({**ctl, "target": target})
        assert (reason is None) == ok, (target, reason)


def test_parameter_ranges_come_from_the_hardware() -> None:
    assert PLANT_PARAMS["u_max"].hi == 110.0 and CONTROLLER_PARAMS["u_max"].hi == 110.0
    with pytest.raises(ParamError):
        PLANT_PARAMS["u_max"].check(1000.0)
    with pytest.raises(ParamError):
        LOOP_PARAMS["stale_timeout"].check(1000.0)
    LOOP_PARAMS["stale_timeout"].check(3.0)


def test_start_up_rule_the_newcomer_refuses_an_older_node_reports() -> None:
    ctl = values("paper-sim", "dfcf", CONTROLLER_PARAMS)
    bad_est = values("paper-sim", "dfcf", ESTIMATOR_PARAMS, turns=2000)
    # The estimator starts after the controller: it refuses.
    g = LoopGuard("paper-sim", ESTIMATOR, started_ns=2)
    assert g.start(bad_est) is None and g.state == loop_check.PENDING
    g.update(CONTROLLER, ctl, started_ns=1)
    assert g.review(bad_est) == loop_check.REFUSE and "unstable" in (g.reason or "")
    # The controller, older and confirmed: the loop is unsafe (it uses no estimate).
    c = LoopGuard("paper-sim", CONTROLLER, started_ns=1)
    assert c.start(ctl) is None and c.state == loop_check.PENDING  # estimator unknown
    c.update(ESTIMATOR, values("paper-sim", "dfcf", ESTIMATOR_PARAMS), started_ns=0)
    assert c.review(ctl) == loop_check.OK and c.confirmed
    c.update(ESTIMATOR, bad_est, started_ns=2)
    assert c.review(ctl) == loop_check.UNSAFE
    assert "disturbance_estimator" in (c.reason or "")
    # An unstable PID is refused at once, whatever else is known.
    assert "unstable" in (LoopGuard("paper-sim", CONTROLLER, 0).start({**ctl, "k_d": 0.0}) or "")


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
