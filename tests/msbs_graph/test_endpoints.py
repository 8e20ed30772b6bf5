"""Inputs of the rclpy layer (msbs_graph.endpoints): a Polled input records when DDS
received the message it takes.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import rclpy  # noqa: F401 - the node tests need it; a missing rclpy fails, never skips

import msbs_graph as graph

# ---------------------------------------------------------------- Polled.received_ns


def test_polled_take_records_when_dds_received_the_message(make_node: Callable[..., Any]) -> None:
    from msbs_interfaces.msg import PositionMeasurement

    topic = "/msbs_test/polled_received"
    pub = make_node("polled_pub").create_publisher(
        PositionMeasurement, topic, graph.publisher_qos()
    )
    polled = graph.Polled(
        make_node("polled_sub"), PositionMeasurement, topic, graph.input_qos(lockstep=False)
    )
    assert polled.received_ns == 0 and polled.take() is None and polled.received_ns == 0
    deadline = time.monotonic() + 10.0
    while pub.get_subscription_count() < 1 or polled.get_publisher_count() < 1:
        assert time.monotonic() < deadline, "publisher and Polled did not match"
        time.sleep(0.01)

    def send_and_take(k: int) -> tuple[Any, int, int]:
        msg = PositionMeasurement()
        msg.sample_index = k
        t0 = time.time_ns()
        pub.publish(msg)
        end = time.monotonic() + 5.0
        while (got := polled.take()) is None:
            assert time.monotonic() < end, f"message {k} never arrived"
            time.sleep(0.0005)
        return got, t0, time.time_ns()

    got, t0, t1 = send_and_take(1)
    assert got.sample_index == 1
    assert t0 <= polled.received_ns <= t1  # the system clock, as the stamps
    first = polled.received_ns
    assert polled.take() is None and polled.received_ns == first  # nothing new: kept
    time.sleep(0.002)
    got, t0, t1 = send_and_take(2)
    assert got.sample_index == 2 and t0 <= polled.received_ns <= t1
    assert polled.received_ns - first >= 2_000_000
