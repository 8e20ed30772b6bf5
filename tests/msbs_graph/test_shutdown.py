"""msbs_graph.shutdown: the process member's defaults and a loop node's final report
(outlets acknowledged, the last /diagnostics marked final_report, one log line)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from msbs import topics
from msbs_graph.diagnostics import Diagnostics
from msbs_graph.endpoints import Outlet
from msbs_graph.notes import OK
from msbs_graph.shutdown import ProcessMember, final_report, sent_text


def test_a_process_member_by_default_closes_quietly_and_exits_0(ros_context: Any) -> None:
    member = ProcessMember("member_defaults", context=ros_context)
    try:
        assert member.stop_requested is False
        member.close()
        assert member.exit_code() == 0
    finally:
        member.destroy_node()


class _Log:
    def __init__(self, logger: Any) -> None:
        self.inner = logger
        self.lines: list[str] = []

    def info(self, text: str) -> None:
        self.lines.append(text)

    def warning(self, text: str) -> None:
        self.lines.append("WARN " + text)


def test_the_final_report_is_marked_final_after_the_outlets_are_acknowledged(
    make_node: Callable[..., Any], spin_until: Callable[..., bool], ros_executor: Any
) -> None:
    node = make_node("shutdown_part")
    log = _Log(node.get_logger())
    node.get_logger = lambda: log  # the log line, read back here
    qos = QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=10,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )
    out = Outlet(node.create_publisher(String, "/shutdown_test/out", qos), "/shutdown_test/out")
    listener = make_node("shutdown_part_listener")
    got: list[DiagnosticArray] = []
    strings: list[String] = []
    listener.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, got.append, 10)
    listener.create_subscription(String, "/shutdown_test/out", strings.append, qos)
    diag = Diagnostics(
        node,
        3600.0,
        node.get_clock(),
        lambda: (OK, "done", {"sample": 9}),
        lambda: [("sent:" + out.topic, str(out.sent))],
        lambda: None,
    )
    assert spin_until(
        lambda: out.pub.get_subscription_count() >= 1 and diag.pub.get_subscription_count() >= 1
    )
    out.publish(String(data="last"))
    out.publish(String(data="words"))
    assert sent_text([out]) == "/shutdown_test/out=2"
    # The listener acknowledges only while it is spun: spin it from a thread meanwhile.
    import threading

    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            ros_executor.spin_once(timeout_sec=0.05)

    t = threading.Thread(target=spin)
    t.start()
    try:
        final_report(node, [out], diag)
    finally:
        stop.set()
        t.join()
    assert spin_until(lambda: bool(got) and len(strings) == 2)
    st = got[-1].status[0]
    keys = [(kv.key, kv.value) for kv in st.values]
    assert keys == [("sample", "9"), ("sent:/shutdown_test/out", "2"), ("final_report", "true")]
    assert log.lines == ["shutting down; sent: /shutdown_test/out=2"]
