"""The controller's watchdog (msbs_controller.controller_node): a timer event that races a
fresh sample sends nothing; a really stale input gives the safe output, counted once,
until samples return.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import rclpy  # noqa: F401 - the node tests need it; a missing rclpy fails, never skips

import msbs_graph as graph
from msbs import topics

# --------------------------------------------------------- controller watchdog race


class _InertTimer:
    """Stands in for the controller's watchdog timer: the test fires _watch() itself."""

    def reset(self) -> None:
        """Nothing to re-arm."""

    def cancel(self) -> None:
        """Nothing to cancel."""


def test_a_watchdog_event_right_after_a_sample_sends_nothing(ros_context: Any) -> None:
    from rclpy.node import Node

    from msbs.control.dfcf import STATUS_OK, STATUS_STALE_INPUT
    from msbs_controller.controller_node import ControllerNode
    from msbs_interfaces.msg import CoilCommand, CoilCurrent, PositionMeasurement

    # Every watchdog event below is the test calling _watch() itself, as the timer would:
    # the node's own timer is cancelled, since on a loaded machine the test's own pauses
    # between samples can outlast even the longest stale timeout (10 periods of 10 ms).
    executor = graph.make_executor("events", ros_context)
    ctl = ControllerNode(
        context=ros_context,
        parameter_overrides=graph.overrides(
            {"preset": "paper-sim", "stale_timeout": 10.0, "control_period": 0.01}
        ),
    )
    feeder = Node("watchdog_feeder", context=ros_context)
    try:
        qos = graph.publisher_qos()
        pos_pub = feeder.create_publisher(PositionMeasurement, topics.POSITION, qos)
        cur_pub = feeder.create_publisher(CoilCurrent, topics.CURRENT, qos)
        commands: list[Any] = []
        feeder.create_subscription(
            CoilCommand, topics.COMMAND, commands.append, graph.input_qos(lockstep=True)
        )
        # Cancelling is not enough: each accepted sample calls watchdog.reset(), which
        # re-arms a cancelled ROS timer, and a loaded machine's pause of more than 10
        # periods then fired it for real (a stale command for sample 2, seen under load).
        ctl.watchdog.cancel()
        ctl.destroy_timer(ctl.watchdog)
        ctl.watchdog = _InertTimer()
        executor.add_node(ctl)
        executor.add_node(feeder)

        def spin(predicate: Callable[[], bool], seconds: float) -> bool:
            end = time.monotonic() + seconds
            while not predicate():
                if time.monotonic() > end:
                    return False
                executor.spin_once(timeout_sec=0.005)
            return True

        assert spin(
            lambda: (
                pos_pub.get_subscription_count() >= 1
                and cur_pub.get_subscription_count() >= 1
                and ctl.out.pub.get_subscription_count() >= 1
            ),
            10.0,
        )

        def sample(k: int) -> Any:
            cur = CoilCurrent()
            cur.sample_index, cur.current, cur.valid = k, 0.0, True
            cur_pub.publish(cur)
            spin(lambda: False, 0.002)  # the controller takes the current with the position
            pos = PositionMeasurement()
            pos.sample_index, pos.position, pos.valid = k, 0.12, True
            pos.header.stamp.sec, pos.header.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)
            sent = len(commands)
            pos_pub.publish(pos)
            assert spin(lambda: any(c.sample_index == k for c in commands[sent:]), 10.0), (
                f"no command for sample {k}"
            )
            return next(c for c in commands[sent:] if c.sample_index == k)

        ctl._watch()  # before any sample: nothing to guard
        assert not spin(lambda: bool(commands), 0.05)

        def watch_right_after_sample() -> None:
            # A timer event that was queued just before the sample re-armed the watchdog.
            # The sample's receipt is pinned to now: on a loaded machine this call can come
            # more than stale_timeout after the real receipt, which would really be stale.
            ctl.y_rx_ns = time.monotonic_ns()
            ctl._watch()

        c = sample(0)
        assert c.status == STATUS_OK and not c.safe_output and len(commands) == 1
        # Well within stale_timeout periods of the sample, the event must send nothing.
        watch_right_after_sample()
        assert not spin(lambda: len(commands) > 1, 0.05), (
            f"the watchdog answered a fresh sample: {commands[1:]}"
        )
        assert ctl.counts["stale_events"] == 0 and ctl.counts["safe_cycles"] == 0
        c = sample(1)
        watch_right_after_sample()
        assert not spin(lambda: len(commands) > 2, 0.05)
        assert c.status == STATUS_OK and ctl.counts["stale_events"] == 0

        # The last sample is really stale_timeout periods old: the safe output for the
        # step answered last, repeated by each further event, counted as one stale event.
        # (And the plant has stepped on: its current is stale_timeout steps past the
        # position; a stall of the whole process is no stale input, test_nodes.py.)
        ctl.y_rx_ns -= round(ctl.stale * ctl.dt * 1e9) + 1_000_000
        ctl.i_k = ctl.pos.k + int(ctl.stale)
        ctl._watch()
        assert spin(lambda: len(commands) > 2, 5.0)
        c = commands[2]
        assert c.safe_output and c.status == STATUS_STALE_INPUT and c.voltage == 0.0
        assert c.sample_index == ctl.i_k and ctl.counts["stale_events"] == 1
        ctl._watch()
        assert spin(lambda: len(commands) > 3, 5.0)
        assert commands[3].status == STATUS_STALE_INPUT and ctl.counts["stale_events"] == 1
        c = sample(2)  # samples return: control resumes on that sample
        assert c.status == STATUS_OK and not c.safe_output
        watch_right_after_sample()
        assert not spin(lambda: len(commands) > 5, 0.05) and len(commands) == 5
    finally:
        for n in (ctl, feeder):
            executor.remove_node(n)
            n.destroy_node()
        executor.shutdown()
