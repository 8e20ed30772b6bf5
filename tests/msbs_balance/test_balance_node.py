"""The balance node: readings on /msbs/balance/wrench from published estimates, stamped
with the instant they refer to; a bad calibration file is refused by name."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from msbs.params import ParamError
from msbs_graph.parameters import overrides


def test_readings_from_estimates(
    ros_context: Any, ros_executor: Any, make_node: Any, spin_until: Callable[..., bool]
) -> None:
    from geometry_msgs.msg import WrenchStamped

    from msbs.topics import ESTIMATE
    from msbs_balance.balance_node import WRENCH, BalanceNode
    from msbs_graph.qos import publisher_qos
    from msbs_interfaces.msg import DisturbanceEstimate

    node = BalanceNode(
        context=ros_context,
        parameter_overrides=overrides({"output_rate": 500.0, "bandwidth": 100.0, "niceness": 0}),
    )
    ros_executor.add_node(node)
    try:
        helper = make_node("balance_test")
        got: list[Any] = []
        helper.create_subscription(WrenchStamped, WRENCH, got.append, 100)
        pub = helper.create_publisher(DisturbanceEstimate, ESTIMATE, publisher_qos())
        assert spin_until(lambda: pub.get_subscription_count() >= 1, 20.0)
        n = 400
        for k in range(n):
            m = DisturbanceEstimate(
                sample_index=k,
                estimator="leso",
                position_filtered=0.12,
                em_force_estimate=0.25,
                disturbance_estimate=0.25,
                valid=True,
            )
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * 500_000, 1_000_000_000)
            pub.publish(m)
        # Readings at k = 52, 56, ... 396: every 4th, once the 53-sample span is full.
        assert spin_until(lambda: len(got) >= 87, 20.0), len(got)
        assert all(abs(w.wrench.force.x - 0.25) < 1e-9 for w in got)
        assert got[0].header.frame_id == "msbs_balance"
        delay = node.core.delay_samples
        first = got[0].header.stamp.sec + got[0].header.stamp.nanosec * 1e-9
        assert first == pytest.approx((52 - delay) * 5e-4, abs=1e-9)
    finally:
        ros_executor.remove_node(node)
        node.destroy_node()


def test_a_missing_calibration_file_is_refused(ros_context: Any, tmp_path: Path) -> None:
    from msbs_balance.balance_node import BalanceNode

    with pytest.raises(ParamError, match="no such file"):
        BalanceNode(
            context=ros_context,
            parameter_overrides=overrides(
                {"calibration_file": str(tmp_path / "missing.yaml"), "niceness": 0}
            ),
        )
