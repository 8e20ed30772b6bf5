"""msbs_graph.wire through a real ROS graph: a typed publisher's messages taken raw by a
Polled input, packed bytes received by a typed subscription, a malformed message skipped.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Iterator
from typing import Any

import pytest
import rclpy  # noqa: F401 - a missing rclpy fails, never skips
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from wire_cases import (
    MSBS_TYPES,
    _assert_values,
    _from_msg,
    _kinds,
    _random_values,
    _to_msg,
    _type,
)

import msbs_graph as graph
from msbs_graph.wire import WireError, codec

# ------------------------------------------------------------------------ through ROS 2


def _qos() -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=10,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


def _ros_values(name: str) -> tuple[Any, ...]:
    """Seeded values with non-ASCII strings, 2**64-1 in every uint64, the first double NaN
    and the last -inf."""
    values = list(_random_values(name, random.Random(f"ros {name}")))
    kinds = _kinds(name)
    for j, k in enumerate(kinds):
        if k == "string":
            values[j] = "ccd/ünï €😀"[: 3 + j]
        elif k == "uint64":
            values[j] = 2**64 - 1
    doubles = [j for j, k in enumerate(kinds) if k == "double"]
    if doubles:
        values[doubles[0]], values[doubles[-1]] = math.nan, -math.inf
    return tuple(values)


@pytest.fixture
def passive_node(ros_context: Any) -> Iterator[Node]:
    """A node no executor spins, for Polled inputs (as LoopNode.polled makes one)."""
    node = Node(
        "wire_test_inputs", context=ros_context, enable_rosout=False, start_parameter_services=False
    )
    yield node
    node.destroy_node()


def test_typed_publish_taken_by_polled(
    make_node: Callable[..., Any], passive_node: Node, spin_until: Callable[..., bool]
) -> None:
    node = make_node("wire_test_typed_pub")
    pubs, inputs, sent = {}, {}, {}
    for name in MSBS_TYPES:
        topic = f"/wire_test/typed/{name.split('/')[1]}"
        pubs[name] = node.create_publisher(_type(name), topic, _qos())
        inputs[name] = graph.Polled(passive_node, _type(name), topic, _qos())
    assert spin_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs.values()))
    assert all(i.get_publisher_count() == 1 for i in inputs.values())
    for name, pub in pubs.items():
        sent[name] = _ros_values(name)
        pub.publish(_to_msg(name, sent[name]))
    got: dict[str, Any] = {}

    def poll() -> bool:
        for name, inp in inputs.items():
            if name not in got and (rec := inp.take()) is not None:
                got[name] = rec
        return len(got) == len(inputs)

    assert spin_until(poll), f"received only {sorted(got)}"
    for name, rec in got.items():
        assert type(rec) is codec(_type(name)).record
        _assert_values(name, rec, sent[name])
        assert inputs[name].malformed == 0 and inputs[name].received_ns > 0
        assert inputs[name].take() is None
    ps = got["msbs_interfaces/PlantState"]
    assert ps.step == 2**64 - 1 and ps.frame_id == sent["msbs_interfaces/PlantState"][2]


def test_packed_bytes_received_typed(
    make_node: Callable[..., Any], passive_node: Node, spin_until: Callable[..., bool]
) -> None:
    pub_node = make_node("wire_test_raw_pub")
    sub_node = make_node("wire_test_typed_sub")
    got: dict[str, Any] = {}
    pubs, raws, sent = {}, {}, {}
    for name in MSBS_TYPES:
        topic = f"/wire_test/raw/{name.split('/')[1]}"
        pubs[name] = pub_node.create_publisher(_type(name), topic, _qos())
        sub_node.create_subscription(
            _type(name), topic, lambda m, n=name: got.setdefault(n, m), _qos()
        )
        raws[name] = graph.Polled(passive_node, _type(name), topic, _qos())
    assert spin_until(lambda: all(p.get_subscription_count() >= 2 for p in pubs.values()))
    for name, pub in pubs.items():
        sent[name] = _ros_values(name)
        pub.publish(codec(_type(name)).pack(*sent[name]))
    assert spin_until(lambda: len(got) == len(pubs)), f"received only {sorted(got)}"
    for name, msg in got.items():
        assert isinstance(msg, _type(name))
        _assert_values(name, _from_msg(name, msg), sent[name])
        rec = raws[name].take()
        assert rec is not None
        _assert_values(name, rec, sent[name])


def test_polled_skips_a_malformed_message(
    make_node: Callable[..., Any], passive_node: Node, spin_until: Callable[..., bool]
) -> None:
    node = make_node("wire_test_bad_pub")
    name = "msbs_interfaces/PositionMeasurement"
    topic = "/wire_test/malformed"
    errors: list[tuple[str, Exception]] = []
    pub = node.create_publisher(_type(name), topic, _qos())
    inp = graph.Polled(passive_node, _type(name), topic, _qos(), lambda t, e: errors.append((t, e)))
    assert spin_until(lambda: pub.get_subscription_count() >= 1)
    good = codec(_type(name)).pack(1, 2, "ok", 3, 4.5, True)
    pub.publish(good[:-3])  # truncated
    pub.publish(good)
    got: list[Any] = []

    def poll() -> bool:
        rec = inp.take()
        if rec is not None:
            got.append(rec)
        return bool(got)

    assert spin_until(poll)
    rec = got[0]
    assert rec == (1, 2, "ok", 3, 4.5, True)
    assert inp.malformed == 1
    assert len(errors) == 1 and errors[0][0] == topic
    assert isinstance(errors[0][1], WireError)
    assert str(errors[0][1]).startswith("PositionMeasurement:")
