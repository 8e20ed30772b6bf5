"""sixdof_controller's lift-off reference (msbs.sixdof.support.LiftReference, built by
msbs.sixdof.step.lift_reference_of as the offline loop builds it): present with lift_time > 0,
absent with 0, kept in step across a rebuild of the controller (a parameter change, a late
joiner's restart), and the schedule is FIXED while the node runs."""

from __future__ import annotations

from typing import Any

import rclpy  # noqa: F401 - the node tests need it; a missing rclpy fails, never skips
from rclpy.parameter import Parameter

import msbs_graph as graph
from msbs_controller.sixdof_controller_node import SixDofControllerNode


def _node(ros_context: Any, name: str, **values: object) -> Any:
    params = {"preset": "paper-sim", "lockstep": True, **values}
    return SixDofControllerNode(
        node_name=name, context=ros_context, parameter_overrides=graph.overrides(params)
    )


def test_the_lift_reference_is_built_kept_across_a_rebuild_and_fixed(ros_context: Any) -> None:
    plain = _node(ros_context, "controller_no_lift")
    lift = _node(ros_context, "controller_lift", lift_time=1.0, lift_start=0.25)
    try:
        assert plain.ctl.reference is None
        ref = lift.ctl.reference
        assert ref is not None and ref.settings.lift_time == 1.0
        assert ref.settings.lift_start == 0.25
        # What it measured so far (the rest pose over 40 samples) survives the rebuild.
        ref.rest, ref.n_rest, ref.k = [1e-4, -5e-3, 2e-4, -3e-4], 40, 40
        lift.ctl.estop()
        lift.lockstep_restart(37)
        new = lift.ctl.reference
        assert new is not None and new is not ref and lift.ctl.estopped
        assert (new.k, new.n_rest, new.rest) == (37, 40, [1e-4, -5e-3, 2e-4, -3e-4])
        assert new.loops is lift.ctl.loops  # it drives the new controller's loops
        result = lift.set_parameters([Parameter("lift_time", value=2.0)])[0]
        assert not result.successful and "lift_time" in result.reason, result.reason
        assert lift.ctl.reference is new
    finally:
        plain.destroy_node()
        lift.destroy_node()
