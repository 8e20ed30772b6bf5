"""The `recorder` node: in-process recording of every msbs type, sim time, signals."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bag_messages import TOPICS, make_message

import msbs_bag as bag
from msbs_bag import writer as bag_writer

N = 300  # per topic; below the recorder's queue depth, above the publishers' (200)


def to_ros(msg: Any, cls: type) -> Any:
    """The rclpy message equal to a rosbags message (fields copied recursively)."""
    out = cls()
    for name, kind in cls.get_fields_and_field_types().items():
        value = getattr(msg, name)
        if "/" in kind:  # nested message, e.g. std_msgs/Header
            pkg, typ = kind.split("/")
            sub = getattr(__import__(f"{pkg}.msg", fromlist=[typ]), typ)
            value = to_ros(value, sub)
        setattr(out, name, value)
    return out


def ros_class(msgtype: str) -> type:
    pkg, kind, name = msgtype.split("/")
    return getattr(__import__(f"{pkg}.{kind}", fromlist=[name]), name)


def publisher_qos() -> Any:
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=200, reliability=ReliabilityPolicy.RELIABLE
    )


def make_publishers(node: Any, topics: dict[str, str]) -> dict[str, Any]:
    return {t: node.create_publisher(ros_class(m), t, publisher_qos()) for t, m in topics.items()}


def publish_all(pubs: dict[str, Any], n: int) -> None:
    store = bag.typestore()
    for k in range(n):
        for topic, pub in pubs.items():
            msgtype = TOPICS[topic]
            pub.publish(to_ros(make_message(store, msgtype, k), ros_class(msgtype)))


def check_recorded(series: dict[str, dict[str, np.ndarray]], topics: list[str], n: int) -> None:
    store = bag.typestore()
    for topic in topics:
        msgtype = TOPICS[topic]
        cols = series[topic]
        assert cols["stamp_ns"].shape == (n,), topic
        for field, _ in store.fielddefs[msgtype][1]:
            if field == "header":
                continue
            want = [getattr(make_message(store, msgtype, k), field) for k in range(n)]
            got = cols[field]
            if got.dtype.kind == "f":
                np.testing.assert_array_equal(
                    got, np.asarray(want, float), err_msg=f"{topic} {field}"
                )
            else:
                assert got.tolist() == want, (topic, field)
        assert cols["stamp_ns"].tolist() == [(100 + k) * 10**9 + 500_000 * k for k in range(n)]


def start_recorder(ros_context: Any, ros_executor: Any, **params: Any) -> Any:
    from rclpy.parameter import Parameter

    from msbs_bringup.recorder_node import Recorder

    overrides = [Parameter(name, value=value) for name, value in params.items()]
    recorder = Recorder(context=ros_context, parameter_overrides=overrides)
    ros_executor.add_node(recorder)
    return recorder


def stop_recorder(recorder: Any, ros_executor: Any) -> None:
    recorder.stop()
    ros_executor.remove_node(recorder)
    recorder.destroy_node()


@pytest.mark.parametrize("storage", bag.STORAGES)
def test_records_every_message_of_every_type(
    tmp_path: Path, storage: str, ros_context: Any, ros_executor: Any, make_node: Any,
    spin_until: Any,
) -> None:  # fmt: skip
    pubs = make_publishers(make_node("fake_graph"), TOPICS)
    path = tmp_path / "run"
    t0 = time.time_ns()
    recorder = start_recorder(
        ros_context, ros_executor, output=str(path), storage=storage, discovery_period=0.1
    )
    try:
        assert spin_until(lambda: all(p.get_subscription_count() for p in pubs.values()))
        publish_all(pubs, N)
        assert spin_until(lambda: recorder.counts == dict.fromkeys(TOPICS, N))
    finally:
        stop_recorder(recorder, ros_executor)
    t1 = time.time_ns()

    info = bag.bag_info(path)
    assert info.complete and info.storage == storage
    assert {t: (i.msgtype, i.count) for t, i in info.topics.items()} == {
        t: (m, N) for t, m in TOPICS.items()
    }
    series = bag.read_series(path)
    check_recorded(series, list(TOPICS), N)
    for cols in series.values():  # real time: stored at the receive time
        log = cols["log_time_ns"]
        assert t0 <= log[0] and log[-1] <= t1 and np.all(np.diff(log) >= 0)


def test_sim_time_uses_stamps_and_finds_late_topics(
    tmp_path: Path, ros_context: Any, ros_executor: Any, make_node: Any, spin_until: Any
) -> None:
    from builtin_interfaces.msg import Time
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    graph = make_node("fake_graph", parameter_overrides=[Parameter("use_sim_time", value=True)])
    early = {t: TOPICS[t] for t in ["/msbs/plant/state", "/msbs/sensors/position"]}
    pubs = make_publishers(graph, early)
    clock_pub = graph.create_publisher(Clock, "/clock", publisher_qos())
    other = graph.create_publisher(Clock, "/not_msbs", publisher_qos())
    path = tmp_path / "sim"
    recorder = start_recorder(
        ros_context, ros_executor, output=str(path), use_sim_time=True, discovery_period=0.1
    )
    try:
        assert spin_until(lambda: set(recorder._subs) == {*early, "/clock"})
        late = make_publishers(
            graph, {"/msbs/controller/command": TOPICS["/msbs/controller/command"]}
        )
        pubs.update(late)
        assert spin_until(lambda: "/msbs/controller/command" in recorder._subs)
        assert spin_until(lambda: all(p.get_subscription_count() for p in pubs.values()))
        publish_all(pubs, N)
        for k in range(N):
            clock_pub.publish(Clock(clock=to_ros(_time(k), Time)))
        other.publish(Clock())
        expected = {**dict.fromkeys(pubs, N), "/clock": N}
        assert spin_until(lambda: recorder.counts == expected)
    finally:
        stop_recorder(recorder, ros_executor)

    series = bag.read_series(path)
    assert set(series) == set(expected)
    check_recorded(series, list(pubs), N)
    for topic in pubs:  # sim time: stored at the header stamp
        assert series[topic]["log_time_ns"].tolist() == series[topic]["stamp_ns"].tolist()
    clock_ns = [(100 + k) * 10**9 + 500_000 * k for k in range(N)]
    assert series["/clock"]["clock_ns"].tolist() == clock_ns
    assert series["/clock"]["log_time_ns"].tolist() == clock_ns


@pytest.mark.parametrize("records_clock", [True, False])
def test_sim_time_of_an_unstamped_message_is_the_newest_clock_taken(
    tmp_path: Path,
    ros_context: Any,
    ros_executor: Any,
    make_node: Any,
    spin_until: Any,
    records_clock: bool,
) -> None:
    """An unstamped message is stored at the newest /clock the recorder took before it,
    whether /clock is recorded or only read for the time; and the recorder has no /clock
    subscription of rclpy's (its callback per message cost 45 % of the recorder's CPU)."""
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String

    graph = make_node("fake_graph")
    clock_pub = graph.create_publisher(Clock, "/clock", publisher_qos())
    note = graph.create_publisher(String, "/msbs/note", publisher_qos())
    topics = ["/msbs/note", "/clock"] if records_clock else ["/msbs/note"]
    path = tmp_path / "sim"
    recorder = start_recorder(
        ros_context,
        ros_executor,
        output=str(path),
        use_sim_time=True,
        discovery_period=0.1,
        topics=topics,
    )
    try:
        assert spin_until(lambda: "/msbs/note" in recorder._subs)
        assert "/clock" not in [s.topic_name for s in recorder.subscriptions]
        assert spin_until(lambda: note.get_subscription_count() >= 1)
        assert spin_until(lambda: clock_pub.get_subscription_count() >= 1)
        stored = []
        for k, sec in enumerate((7, 9)):
            clock_pub.publish(Clock(clock=Time(sec=sec, nanosec=250)))
            assert spin_until(lambda sec=sec: recorder._sim_ns == sec * 10**9 + 250)
            note.publish(String(data=str(k)))
            assert spin_until(lambda k=k: recorder.counts.get("/msbs/note") == k + 1)
            stored.append(sec * 10**9 + 250)
    finally:
        stop_recorder(recorder, ros_executor)
    series = bag.read_series(path)
    assert series["/msbs/note"]["log_time_ns"].tolist() == stored
    assert ("/clock" in series) == records_clock


def _time(k: int) -> Any:
    return make_message(bag.typestore(), TOPICS["/msbs/plant/state"], k).header.stamp


def test_refuses_an_existing_bag(tmp_path: Path, ros_context: Any, ros_executor: Any) -> None:
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "metadata.yaml").write_text("keep")
    with pytest.raises(bag.BagExistsError, match="is an existing bag; refusing to overwrite"):
        start_recorder(ros_context, ros_executor, output=str(tmp_path / "old"))
    assert (tmp_path / "old" / "metadata.yaml").read_text() == "keep"
    with pytest.raises(ValueError, match="unknown bag storage 'zip'"):
        start_recorder(ros_context, ros_executor, output=str(tmp_path / "b"), storage="zip")
    with pytest.raises(ValueError, match="topics must be absolute names"):
        start_recorder(ros_context, ros_executor, output=str(tmp_path / "c"), topics=["msbs/x"])


def recorder_process(*ros_args: str) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "msbs_bringup.recorder_node", "--ros-args", *ros_args]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_signal_closes_a_complete_bag(
    tmp_path: Path, signum: int, make_node: Any, spin_until: Any
) -> None:
    topics = ["/msbs/plant/state", "/msbs/controller/command"]
    pubs = make_publishers(make_node("fake_graph"), {t: TOPICS[t] for t in topics})
    path = tmp_path / "run"
    proc = recorder_process(
        "-p", f"output:={path}", "-p", "discovery_period:=0.1", "-p", f"topics:={topics}"
    )  # fmt: skip
    try:
        assert spin_until(
            lambda: all(p.get_subscription_count() for p in pubs.values()), timeout_sec=30
        )
        publish_all(pubs, N)
        assert all(p.wait_for_all_acked() for p in pubs.values())
        proc.send_signal(signum)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out
    assert "Traceback" not in out
    assert f"bag {path} complete: {2 * N} messages" in out
    info = bag.bag_info(path)
    assert info.complete
    assert {t: i.count for t, i in info.topics.items()} == dict.fromkeys(topics, N)
    check_recorded(bag.read_series(path), topics, N)


def test_bad_output_exits_with_a_clear_error(tmp_path: Path) -> None:
    proc = recorder_process("-p", f"output:={tmp_path / 'missing' / 'run'}")
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert f"parent directory {tmp_path / 'missing'} does not exist" in out
    assert "Traceback" not in out
    assert os.listdir(tmp_path) == []


def test_full_disk_stops_recording_and_keeps_what_was_flushed(
    tmp_path: Path, ros_context: Any, ros_executor: Any, make_node: Any, spin_until: Any,
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    # A real SQLITE_FULL: the bag's database may not grow past 12 pages.
    init = bag_writer._Sqlite3Storage.__init__

    def small_db(self: Any, *args: Any) -> None:
        init(self, *args)
        self.conn.execute("PRAGMA max_page_count = 12")

    monkeypatch.setattr(bag_writer._Sqlite3Storage, "__init__", small_db)
    topic = "/msbs/plant/state"
    pubs = make_publishers(make_node("fake_graph"), {topic: TOPICS[topic]})
    path = tmp_path / "full"
    recorder = start_recorder(
        ros_context, ros_executor, output=str(path), storage="sqlite3", flush_period=0.01,
        discovery_period=0.1,
    )  # fmt: skip
    try:
        assert spin_until(lambda: pubs[topic].get_subscription_count() > 0)
        for _ in range(20):  # publish in rounds until the database is full
            publish_all(pubs, 100)
            if spin_until(lambda: recorder.failed is not None, timeout_sec=1.0):
                break
        assert isinstance(recorder.failed, bag.BagDiskFullError), recorder.failed
        assert recorder.stop_requested
    finally:
        stop_recorder(recorder, ros_executor)
    kept = recorder.writer.flushed_counts[topic]
    assert kept > 0
    info = bag.bag_info(path)
    assert not info.complete and info.topics[topic].count == kept
    steps = bag.read_series(path)[topic]["step"].tolist()
    assert steps == [
        make_message(bag.typestore(), TOPICS[topic], k % 100).step for k in range(kept)
    ]
