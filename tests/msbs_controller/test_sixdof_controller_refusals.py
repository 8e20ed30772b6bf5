"""sixdof_controller's report of refused inputs (msbs.sixdof.controller: a compensation
beyond its bound, x's or a lateral axis's; an x position outside the gap): counted in its
diagnostics with the last refusal in words, and WARN for the window that had one, as the
one-axis controller's."""

from __future__ import annotations

from typing import Any

import rclpy  # noqa: F401 - the node tests need it; a missing rclpy fails, never skips

import msbs_graph as graph
from msbs_controller.sixdof_controller_node import SixDofControllerNode
from msbs_graph.loop_node import OK, WARN

POSE = [0.1205, 1e-4, 0.0, 0.0, 0.0]


def _node(ros_context: Any, name: str) -> SixDofControllerNode:
    """A 6-DOF controller node with an estimate on every axis (estimate_axes=all)."""
    params = {"preset": "paper-sim", "lockstep": True, "estimate_axes": "all"}
    return SixDofControllerNode(
        node_name=name, context=ros_context, parameter_overrides=graph.overrides(params)
    )


def test_a_refused_estimate_makes_the_window_warn_and_is_named(ros_context: Any) -> None:
    node = _node(ros_context, "controller_refusals")
    try:
        cur = [0.0] * 10
        node.ctl.update(POSE, cur, [0.0, 0.01, 0.0, 0.0, 0.0])
        node.answered_k = 0
        level, text, fields = node.report()
        assert level == OK and fields["compensation_refusals"] == 0, (level, text)
        node.ctl.update(POSE, cur, [0.0, 1e6, 0.0, 0.0, 0.0])  # a forged meganewton on y
        node.ctl.update(POSE, cur, [1e6, 0.0, 0.0, 0.0, 0.0])  # and on x
        level, text, fields = node.report()
        assert level == WARN, (level, text)
        assert text.startswith("refused 2 compensations, 0 positions: compensation "), text
        assert fields["compensation_refusals"] == 2
        assert "beyond its" in str(fields["last_refusal"])
        node.ctl.update([0.3, *POSE[1:]], cur)  # x outside the gap
        level, text, fields = node.report()
        assert level == WARN and "refused 0 compensations, 1 positions: position 0.3 m" in text
        assert fields["out_of_range_positions"] == 1
        node.ctl.update(POSE, cur)
        level, text, _ = node.report()  # a window with none: OK again
        assert level == OK, (level, text)
    finally:
        node.destroy_node()


def test_the_counts_go_on_across_a_rebuild(ros_context: Any) -> None:
    # A parameter change or a late joiner rebuilds the controller: the run's refusals,
    # the report's per-window count and the last refusal in words carry on.
    node = _node(ros_context, "controller_rebuilt")
    try:
        cur = [0.0] * 10
        node.answered_k = 0
        for _ in range(2):
            node.ctl.update(POSE, cur, [0.0, 1e6, 0.0, 0.0, 0.0])
        assert node.report()[0] == WARN
        node.lockstep_restart(5)
        assert node.report()[:2] == (OK, "controlling")  # none since the last report
        # x and y refused in one cycle count once; then an x outside the gap.
        node.ctl.update(POSE, cur, [1e6, 1e6, 0.0, 0.0, 0.0])
        node.ctl.update([0.3, *POSE[1:]], cur)
        level, text, fields = node.report()
        assert level == WARN and text.startswith("refused 1 compensations, 1 positions"), text
        assert fields["compensation_refusals"] == 3 and fields["out_of_range_positions"] == 1
        node.lockstep_restart(9)
        node.ctl.update([0.3, *POSE[1:]], cur)
        level, text, fields = node.report()
        assert level == WARN and "1 positions: position 0.3 m" in text, text
        assert fields["out_of_range_positions"] == 2 and fields["last_refusal"].startswith(
            "position 0.3 m"
        )
    finally:
        node.destroy_node()
