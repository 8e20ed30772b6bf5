"""msbs_graph.endpoints.Outlet in a composed process (in-process delivery on): `send` hands
the local readers the record of the fields it packed (equal, field for field and type for
type, to an unpacking of its bytes), and the outlet writes to DDS only from the first time
its publisher has a matched reader (then always); a reader in another participant that
matches gets what is sent from then on. With in-process delivery off every message is written.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest
import rclpy

from msbs_graph import local_bus, wire
from msbs_graph.endpoints import Outlet, subscribe
from msbs_graph.qos import input_qos, publisher_qos


@pytest.fixture
def bus() -> Iterator[local_bus.LocalBus]:
    """In-process delivery on for the test's endpoints, off again after it."""
    yield local_bus.enable()
    local_bus.disable()


def _position_type() -> type:
    from msbs_interfaces.msg import PositionMeasurement

    return PositionMeasurement


class _CountingOutlet:
    """An Outlet whose DDS writes are counted (its rcl write wrapped)."""

    def __init__(self, node: Any, msg_type: type, topic: str) -> None:
        self.out = Outlet(node.create_publisher(msg_type, topic, publisher_qos()), topic)
        self.writes = 0
        write = self.out._raw

        def counted(raw: bytes) -> None:
            self.writes += 1
            write(raw)

        self.out._raw = counted


def test_send_hands_the_local_readers_the_record_of_its_fields(
    bus: local_bus.LocalBus, make_node: Callable[..., Any]
) -> None:
    msg_type = _position_type()
    topic = "/msbs_test/send/position"
    w = _CountingOutlet(make_node("send_writer"), msg_type, topic)
    got: list[Any] = []
    subscribe(
        make_node("send_reader"), msg_type, topic, lambda raw: None, got.append, input_qos(False)
    )
    fields = (1, 2, "", 7, 0.125, True)
    raw = w.out.send(*fields)
    local_bus.drain()
    assert raw == wire.codec(msg_type).pack(*fields) and w.out.sent == 1
    (rec,) = got
    unpacked = wire.codec(msg_type).unpack(raw)
    assert rec == unpacked and [type(v) for v in rec] == [type(v) for v in unpacked]
    # No reader over DDS (the local one has none while every writer is here): no write.
    assert w.out.pub.get_subscription_count() == 0 and w.writes == 0


def test_a_composed_outlet_writes_to_dds_once_a_reader_matched(
    bus: local_bus.LocalBus,
    make_node: Callable[..., Any],
    spin_until: Callable[..., bool],
    ros_domain_id: int,
) -> None:
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    msg_type = _position_type()
    topic = "/msbs_test/send/remote"
    w = _CountingOutlet(make_node("remote_writer"), msg_type, topic)
    w.out.send(0, 0, "", 0, 0.0, True)
    assert w.writes == 0 and w.out.sent == 1
    other = Context()  # another participant, as another process
    rclpy.init(context=other, domain_id=ros_domain_id)
    try:
        node = rclpy.create_node("remote_reader", context=other)
        executor = SingleThreadedExecutor(context=other)
        executor.add_node(node)
        seen: list[int] = []
        node.create_subscription(
            msg_type, topic, lambda m: seen.append(m.sample_index), input_qos(True)
        )
        assert spin_until(lambda: w.out.pub.get_subscription_count() >= 1, timeout_sec=30.0)
        w.out.send(0, 0, "", 1, 0.5, True)
        assert w.writes == 1 and w.out.sent == 2

        def received() -> bool:
            executor.spin_once(timeout_sec=0.02)
            return 1 in seen

        assert spin_until(received, timeout_sec=30.0), "the matched reader got nothing"
        assert seen == [1]  # the message sent before the match was written to nobody
        # Once a reader has matched, every message is written, whoever reads.
        executor.remove_node(node)
        node.destroy_node()
        assert spin_until(lambda: w.out.pub.get_subscription_count() == 0, timeout_sec=30.0)
        w.out.send(0, 0, "", 2, 0.5, True)
        assert w.writes == 2 and w.out.sent == 3
    finally:
        rclpy.try_shutdown(context=other)


def test_off_every_message_is_written(make_node: Callable[..., Any]) -> None:
    assert local_bus.active() is None
    w = _CountingOutlet(make_node("off_send_writer"), _position_type(), "/msbs_test/send/off")
    w.out.send(0, 0, "", 3, 0.0, False)
    assert w.writes == 1 and w.out.sent == 1
