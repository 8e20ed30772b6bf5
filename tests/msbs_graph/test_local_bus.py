"""In-process delivery (msbs_graph.local_bus): the nodes of one composed process hand their
messages over directly, DDS carries them to the other processes, and a writer in another
process is still read (and this process's own messages are not delivered twice).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest
import rclpy

from msbs_graph import local_bus, wire
from msbs_graph.endpoints import Outlet, Polled, subscribe
from msbs_graph.qos import input_qos, publisher_qos


@pytest.fixture
def bus() -> Iterator[local_bus.LocalBus]:
    """In-process delivery on for the test's endpoints, off again after it."""
    yield local_bus.enable()
    local_bus.disable()


def _position() -> tuple[type, Callable[..., bytes]]:
    from msbs_interfaces.msg import PositionMeasurement

    return PositionMeasurement, wire.codec(PositionMeasurement).pack


def _outlet(node: Any, msg_type: type, topic: str) -> Outlet:
    return Outlet(node.create_publisher(msg_type, topic, publisher_qos()), topic)


def test_local_messages_reach_executed_and_polled_readers_without_dds(
    bus: local_bus.LocalBus, make_node: Callable[..., Any]
) -> None:
    msg_type, pack = _position()
    topic = "/msbs_test/local/position"
    out = _outlet(make_node("local_writer"), msg_type, topic)
    node = make_node("local_reader")
    got: list[Any] = []
    executed = subscribe(node, msg_type, topic, lambda raw: None, got.append, input_qos(False))
    polled = Polled(make_node("local_polled"), msg_type, topic, input_qos(False))  # never spun here
    # No DDS reader while every writer of the topic is here; each counts the writer.
    assert executed.sub is None and polled.sub is None
    assert executed.get_publisher_count() == 1 and polled.get_publisher_count() == 1
    assert out.matched_readers() == 2
    out.publish(pack(1, 2, "", 7, 0.1, True))
    assert got == [] and out.sent == 1  # executed: run by the spin loop's drain
    local_bus.drain()
    assert [m.sample_index for m in got] == [7]
    rec = polled.take()
    assert rec is got[0] and rec.position == 0.1  # one record, shared
    assert polled.received_ns > 0 and polled.take() is None


def test_a_chain_of_callbacks_runs_in_one_drain_and_never_nests(
    bus: local_bus.LocalBus, make_node: Callable[..., Any]
) -> None:
    msg_type, pack = _position()
    first, second = "/msbs_test/local/first", "/msbs_test/local/second"
    node = make_node("local_chain")
    out1, out2 = _outlet(node, msg_type, first), _outlet(node, msg_type, second)
    order: list[str] = []

    def relay(m: Any) -> None:
        order.append(f"relay {m.sample_index} begins")
        out2.publish(pack(0, 0, "", m.sample_index + 1, 0.0, True))
        order.append(f"relay {m.sample_index} ends")

    subscribe(node, msg_type, first, lambda raw: None, relay, input_qos(False))
    subscribe(
        node,
        msg_type,
        second,
        lambda raw: None,
        lambda m: order.append(f"sink {m.sample_index}"),
        input_qos(False),
    )
    out1.publish(pack(0, 0, "", 1, 0.0, True))
    out1.publish(pack(0, 0, "", 10, 0.0, True))
    local_bus.drain()
    assert order == [
        "relay 1 begins",
        "relay 1 ends",
        "relay 10 begins",
        "relay 10 ends",
        "sink 2",
        "sink 11",
    ]


def test_a_writer_elsewhere_is_read_and_own_messages_arrive_once(
    bus: local_bus.LocalBus,
    make_node: Callable[..., Any],
    spin_until: Callable[..., bool],
    ros_context: Any,
    ros_domain_id: int,
) -> None:
    from rclpy.context import Context

    msg_type, pack = _position()
    topic = "/msbs_test/local/shared"
    out = _outlet(make_node("shared_writer"), msg_type, topic)
    node = make_node("shared_reader")
    executed_got: list[int] = []
    executed = subscribe(
        node,
        msg_type,
        topic,
        lambda raw: executed_got.append(wire.codec(msg_type).unpack(raw).sample_index),
        lambda m: executed_got.append(m.sample_index),
        input_qos(False),
    )
    # A polled input's node is never spun (LoopNode's hidden input node).
    passive = rclpy.create_node("shared_polled", context=ros_context)
    polled = Polled(passive, msg_type, topic, input_qos(True))
    # Another participant (as another process): a writer the bus does not know.
    other = Context()
    rclpy.init(context=other, domain_id=ros_domain_id)
    try:
        foreign_node = rclpy.create_node("foreign_writer", context=other)
        foreign = foreign_node.create_publisher(msg_type, topic, publisher_qos())

        def opened() -> bool:
            bus.watch()
            return executed.sub is not None and polled.sub is not None

        assert spin_until(opened, timeout_sec=30.0), "the foreign writer was never seen"
        assert spin_until(
            lambda: executed.get_publisher_count() == 2 and foreign.get_subscription_count() >= 2,
            timeout_sec=30.0,
        ), "the DDS readers did not match both writers"
        assert out.matched_readers() >= 2
        out.publish(pack(0, 0, "", 1, 0.0, True))
        msg = msg_type()
        msg.sample_index = 100
        foreign.publish(msg)
        local_bus.drain()
        assert spin_until(lambda: 100 in executed_got, timeout_sec=10.0)
        taken: list[int] = []
        assert spin_until(
            lambda: (
                (m := polled.take()) is not None
                and taken.append(m.sample_index) is None
                and 100 in taken
            ),
            timeout_sec=10.0,
        )
        # Settle: whatever DDS still delivers of our own message is dropped.
        spin_until(lambda: False, timeout_sec=0.5)
        while (m := polled.take()) is not None:
            taken.append(m.sample_index)
        assert sorted(executed_got) == [1, 100], executed_got
        assert sorted(taken) == [1, 100], taken
    finally:
        passive.destroy_node()
        rclpy.try_shutdown(context=other)


def test_off_an_outlet_and_a_polled_input_use_dds_alone(make_node: Callable[..., Any]) -> None:
    msg_type, _pack = _position()
    topic = "/msbs_test/local/off"
    assert local_bus.active() is None
    out = _outlet(make_node("off_writer"), msg_type, topic)
    polled = Polled(make_node("off_reader"), msg_type, topic, input_qos(False))
    assert polled.sub is not None and polled.local is None
    sub = subscribe(
        make_node("off_exec"), msg_type, topic, lambda raw: None, print, input_qos(False)
    )
    assert isinstance(sub, rclpy.subscription.Subscription)
    assert out.matched_readers() == out.pub.get_subscription_count()
