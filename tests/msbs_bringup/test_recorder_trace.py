"""The recorder fed by a composed loop process's loop trace (msbs_graph.trace): the bag it
writes equals one read topic by topic, and a lost batch is counted and named."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from bag_messages import make_message
from rclpy.serialization import serialize_message
from test_recorder import publisher_qos, ros_class, start_recorder, stop_recorder, to_ros

import msbs_bag as bag
from msbs import topics
from msbs_graph.trace import Tap

N = 300  # per topic: below the publishers' and the recorder's queues
LOOP = {
    topics.STATE: "msbs_interfaces/msg/PlantState",
    topics.CURRENT: "msbs_interfaces/msg/CoilCurrent",
    topics.POSITION: "msbs_interfaces/msg/PositionMeasurement",
    topics.ESTIMATE: "msbs_interfaces/msg/DisturbanceEstimate",
    topics.COMMAND: "msbs_interfaces/msg/CoilCommand",
}


def loop_messages(n: int) -> dict[str, list[bytes]]:
    """n distinct messages of each loop topic, serialized."""
    store = bag.typestore()
    return {
        t: [serialize_message(to_ros(make_message(store, m, k), ros_class(m))) for k in range(n)]
        for t, m in LOOP.items()
    }


def bag_contents(path: Path) -> dict[str, tuple[str, list[bytes]]]:
    """topic -> (type, every message's CDR bytes in order)."""
    out: dict[str, tuple[str, list[bytes]]] = {}
    for topic, msgtype, _t, raw in bag.read_messages(path):
        out.setdefault(topic, (msgtype, []))[1].append(bytes(raw))
    return out


def pump(tap: Tap) -> None:
    now = time.monotonic_ns()
    if tap.due(now):
        tap.flush(now)


def record_direct(path: Path, pubs: dict[str, Any], msgs: dict[str, list[bytes]], ctx: Any) -> None:
    ros_context, ros_executor, spin_until = ctx
    rec = start_recorder(ros_context, ros_executor, output=str(path), discovery_period=0.1)
    try:
        assert spin_until(lambda: all(p.get_subscription_count() for p in pubs.values()))
        for k in range(N):
            for t, p in pubs.items():
                p.publish(msgs[t][k])
        assert spin_until(lambda: rec.counts == dict.fromkeys(LOOP, N))
    finally:
        stop_recorder(rec, ros_executor)


def start_traced(path: Path, tap: Tap, ctx: Any) -> Any:
    """A recorder that has taken the trace's topics (from its heartbeat batches)."""
    carried = set(tap.topics)
    ros_context, ros_executor, spin_until = ctx
    rec = start_recorder(ros_context, ros_executor, output=str(path), discovery_period=0.1)

    def ready() -> bool:
        pump(tap)
        counts = rec.readiness_counts()
        return set(rec._traced) == carried and all(counts["in:" + t] >= 1 for t in carried)

    assert spin_until(ready)
    assert tap.matched() == 1
    return rec


def test_a_trace_fed_bag_equals_a_directly_fed_one(
    tmp_path: Path, ros_context: Any, ros_executor: Any, make_node: Any, spin_until: Any
) -> None:
    ctx = (ros_context, ros_executor, spin_until)
    node = make_node("fake_loop")
    pubs = {t: node.create_publisher(ros_class(m), t, publisher_qos()) for t, m in LOOP.items()}
    msgs = loop_messages(N)
    record_direct(tmp_path / "direct", pubs, msgs, ctx)

    # As a composed loop process: every message on its topic (DDS) and in the trace.
    tap = Tap(ros_context)
    index = {t: tap.index(t, ros_class(m)) for t, m in LOOP.items()}
    rec = start_traced(tmp_path / "traced", tap, ctx)
    try:
        for k in range(N):
            for t, p in pubs.items():
                p.publish(msgs[t][k])
                tap.add(index[t], time.time_ns(), msgs[t][k])  # type: ignore[arg-type]
            if k % 40 == 39:
                tap.flush(time.monotonic_ns())
        assert tap.close()  # the final batch, acknowledged
        assert spin_until(lambda: rec.counts == dict.fromkeys(LOOP, N))
        assert not set(rec._subs) & set(LOOP)  # no loop topic read directly
        assert rec._trace.lost_text() == "" and rec._trace.finished()
    finally:
        stop_recorder(rec, ros_executor)
    direct, traced = bag_contents(tmp_path / "direct"), bag_contents(tmp_path / "traced")
    assert set(direct) == set(LOOP) and traced == direct
    assert bag.bag_info(tmp_path / "traced").complete


def test_a_lost_batch_is_counted_and_named(
    tmp_path: Path, ros_context: Any, ros_executor: Any, spin_until: Any
) -> None:
    ctx = (ros_context, ros_executor, spin_until)
    msgs = loop_messages(30)
    tap = Tap(ros_context)
    state = tap.index(topics.STATE, ros_class(LOOP[topics.STATE]))
    command = tap.index(topics.COMMAND, ros_class(LOOP[topics.COMMAND]))
    assert state is not None and command is not None
    rec = start_traced(tmp_path / "bag", tap, ctx)
    try:
        for k in range(10):
            tap.add(state, time.time_ns(), msgs[topics.STATE][k])
        tap.flush(time.monotonic_ns())
        lost = tap.sequence
        for k in range(10, 17):  # a batch that never arrives
            tap.add(state, time.time_ns(), msgs[topics.STATE][k])
        tap.add(command, time.time_ns(), msgs[topics.COMMAND][0])
        tap.entries = type(tap.entries)()  # the batch dropped
        tap.sequence += 1
        for k in range(17, 30):
            tap.add(state, time.time_ns(), msgs[topics.STATE][k])
        assert tap.close()
        assert spin_until(lambda: rec._trace.finished() and rec.counts[topics.STATE] == 23)
        assert rec._trace.lost_batches == [f"{tap.source}#{lost}"]
        assert rec._trace.lost == {topics.STATE: 7, topics.COMMAND: 1}
        assert rec.readiness_counts()["taken:" + topics.STATE] == 23  # the runner sees 7 missing
    finally:
        stop_recorder(rec, ros_executor)
    stored = bag_contents(tmp_path / "bag")[topics.STATE][1]
    assert stored == msgs[topics.STATE][:10] + msgs[topics.STATE][17:]
