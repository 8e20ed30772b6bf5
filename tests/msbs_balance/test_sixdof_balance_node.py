"""The 6-DOF balance node: spun in-process on synthetic C1 poses and coil currents, it
publishes on /msbs/sixdof/balance/wrench the wrench that holds the rod (-K(pose) I plus
the weight, for a rod at rest), stamped with the instant it refers to; a bad parameter
is refused by name."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from msbs.params import ParamError
from msbs.sixdof.table import hover_pose
from msbs_graph.parameters import overrides

# Currents in coils 1, 3, 5, 7 (the z coils) and 2, 6 (y), 0 and 9 (x) [A].
CURRENTS = (0.5, 4.0, 0.3, 4.5, 0.0, 5.0, -0.3, 4.2, 0.0, 0.5)


def test_the_wrench_from_poses_and_currents(
    ros_context: Any, ros_executor: Any, make_node: Any, spin_until: Callable[..., bool]
) -> None:
    from geometry_msgs.msg import WrenchStamped

    from msbs.sixdof.balance import SixDofSettings
    from msbs.topics import SIXDOF_BALANCE, SIXDOF_CURRENT, SIXDOF_POSE
    from msbs_balance.sixdof_balance_node import FRAME, SixDofBalanceNode
    from msbs_graph.qos import publisher_qos
    from msbs_interfaces.msg import CoilCurrents, PoseMeasurement

    node = SixDofBalanceNode(context=ros_context, parameter_overrides=overrides({"niceness": 0}))
    ros_executor.add_node(node)
    try:
        helper = make_node("sixdof_balance_test")
        got: list[Any] = []
        helper.create_subscription(WrenchStamped, SIXDOF_BALANCE, got.append, 200)
        pose_pub = helper.create_publisher(PoseMeasurement, SIXDOF_POSE, publisher_qos())
        amp_pub = helper.create_publisher(CoilCurrents, SIXDOF_CURRENT, publisher_qos())
        assert spin_until(
            lambda: (
                pose_pub.get_subscription_count() >= 1 and amp_pub.get_subscription_count() >= 1
            ),
            20.0,
        )
        core = node.core
        pose = hover_pose(SixDofSettings.from_values(node.values)).tolist()
        pose[1], pose[3] = 0.0005, 0.004  # off the node, pitched: K away from hover's
        n = 600
        for k in range(n):
            stamp = divmod(k * 500_000, 1_000_000_000)
            c = CoilCurrents(sample_index=k, current=list(CURRENTS), valid=True)
            c.header.stamp.sec, c.header.stamp.nanosec = stamp
            amp_pub.publish(c)  # the currents come first, as the plant sends them
            m = PoseMeasurement(sample_index=k, pitch=pose[3], yaw=pose[4], valid=[True] * 5)
            m.position.x, m.position.y, m.position.z = pose[:3]
            m.header.stamp.sec, m.header.stamp.nanosec = stamp
            pose_pub.publish(m)
        expected_count = len([k for k in range(n) if k % 10 == 0 and k >= core.n - 1])
        assert spin_until(lambda: len(got) >= expected_count, 30.0), len(got)
        # At rest, the wrench that holds the rod: -K(pose) I, plus the weight's m g up.
        k6 = core.table.matrix(pose) @ np.array(CURRENTS)
        force = -k6[:3] + np.array([0.0, 0.0, core.mass * 9.81])
        # The torque without its roll part (the table's K off a node leaves ~5e-5 of it).
        cp = np.cos(pose[3])
        e = np.array([np.cos(pose[4]) * cp, np.sin(pose[4]) * cp, -np.sin(pose[3])])
        torque = -(k6[3:] - k6[3:].dot(e) * e)
        for w in got:
            f = w.wrench.force
            t = w.wrench.torque
            assert (f.x, f.y, f.z) == pytest.approx(tuple(force), abs=1e-9)
            assert (t.x, t.y, t.z) == pytest.approx(tuple(torque), abs=1e-12)
        assert abs(force[0]) > 1e-3 and abs(k6[4]) > 1e-4  # a real x force and pitch torque
        assert got[0].header.frame_id == FRAME
        first = got[0].header.stamp.sec + got[0].header.stamp.nanosec * 1e-9
        k0 = min(k for k in range(n) if k % 10 == 0 and k >= core.n - 1)
        assert first == pytest.approx((k0 - core.delay_samples) * 5e-4, abs=1e-9)
        assert core.outputs == len(got) and core.withheld == 0 and node.unpaired == 0
        _, _, fields = node.report()
        assert fields["roll_torque"].startswith("not measured")
        assert fields["noise_z"] == pytest.approx(0.0, abs=1e-9)
    finally:
        ros_executor.remove_node(node)
        node.destroy_node()


def test_a_bad_parameter_is_refused_by_name(ros_context: Any) -> None:
    from msbs_balance.sixdof_balance_node import SixDofBalanceNode

    with pytest.raises(ParamError, match="output_rate"):
        SixDofBalanceNode(
            context=ros_context, parameter_overrides=overrides({"output_rate": 300.0})
        )
