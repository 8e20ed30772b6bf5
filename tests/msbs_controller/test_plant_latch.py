"""Both controllers follow the plant side's latch (msbs_graph.safety.PlantLatch; docs/bridge.md,
"E-stop chain"): one started while the plant is latched comes up e-stopped, its own ~/rearm
is refused while the plant holds the latch, and the plant's re-arm clears it. The one-axis
controller on /msbs/safety, the 6-DOF one on /msbs/sixdof/safety; the plant is a
SafetyOutlet here (what plant_sim and sixdof_plant_sim publish with)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import pytest
import rclpy  # noqa: F401 - the node tests need it; a missing rclpy fails, never skips
from rclpy.node import Node
from std_srvs.srv import Trigger

import msbs_graph as graph
from msbs_controller.controller_node import ControllerNode
from msbs_controller.sixdof_controller_node import SixDofControllerNode
from msbs_graph.safety import REARM_REFUSED, SAFETY, SIXDOF_SAFETY, SafetyOutlet


@pytest.mark.parametrize(
    ("cls", "topic"),
    [(ControllerNode, SAFETY), (SixDofControllerNode, SIXDOF_SAFETY)],
    ids=["one-axis", "6-DOF"],
)
def test_a_controller_follows_the_plants_latch(ros_context: Any, cls: type, topic: str) -> None:
    executor = graph.make_executor("events", ros_context)
    plant = Node("latch_plant", context=ros_context)
    outlet = SafetyOutlet(plant, topic=topic)
    # Latched before the controller exists: TRANSIENT_LOCAL gives it the state at start.
    assert outlet.update(True, "~/estop service", (1, 0))
    ctl: Any = cls(
        context=ros_context,
        parameter_overrides=graph.overrides({"preset": "paper-sim", "lockstep": True}),
    )
    executor.add_node(plant)
    executor.add_node(ctl)

    def spin(predicate: Callable[[], bool], seconds: float = 30.0) -> bool:
        end = time.monotonic() + seconds
        while not predicate():
            if time.monotonic() > end:
                return False
            executor.spin_once(timeout_sec=0.01)
        return True

    def rearm() -> Any:
        return ctl._rearm(Trigger.Request(), Trigger.Response())

    try:
        assert spin(lambda: ctl.plant_latch.estopped), "the latched state never arrived"
        assert ctl.ctl.estopped  # the law gives 0 V
        assert ctl.notes.states["bridge_estop"] is True  # noted (logged) once
        r = rearm()
        assert not r.success and r.message == REARM_REFUSED
        assert ctl.ctl.estopped
        # The plant's re-arm clears it; the controller's own ~/rearm then has nothing to do.
        assert outlet.update(False, "", (2, 0))
        assert spin(lambda: not ctl.plant_latch.estopped)
        assert not ctl.ctl.estopped and ctl.notes.states["bridge_estop"] is False
        r = rearm()
        assert r.success
        # The controller's own e-stop is its own to clear.
        ctl._estop(Trigger.Request(), Trigger.Response())
        assert ctl.ctl.estopped and not ctl.plant_latch.estopped
        assert rearm().success and not ctl.ctl.estopped
    finally:
        executor.shutdown()
        ctl.destroy_node()
        plant.destroy_node()
