"""msbs_graph.diagnostics: a node's report on /diagnostics (its own fields, then the
common ones, the final flag; values as text; the stamp a node gives, else its clock)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType

from msbs import topics
from msbs_graph.diagnostics import Diagnostics, text
from msbs_graph.notes import WARN


def test_values_are_text_floats_with_six_digits_booleans_lowercase() -> None:
    assert text(0.123456789) == "0.123457"
    assert text(math.nan) == "nan" and text(-math.inf) == "-inf"
    assert text(True) == "true" and text(False) == "false"
    assert text(7) == "7" and text("ok") == "ok"


def test_a_report_carries_the_node_fields_then_the_common_ones_and_the_stamp(
    make_node: Callable[..., Any], spin_until: Callable[..., bool]
) -> None:
    node = make_node("diag_part")
    got: list[DiagnosticArray] = []
    make_node("diag_part_listener").create_subscription(
        DiagnosticArray, topics.DIAGNOSTICS, got.append, 10
    )
    flushed: list[int] = []
    stamp: list[tuple[int, int] | None] = [(12, 345)]
    diag = Diagnostics(
        node,
        3600.0,  # the timer never fires within the test: each report is made by hand
        Clock(clock_type=ClockType.STEADY_TIME),
        lambda: (WARN, "a message", {"sample": 41, "voltage": 1.5, "ok": False}),
        lambda: [("scheduling", "other"), ("sent:/x", "3")],
        lambda: stamp[0],
        before=lambda: flushed.append(1),
    )
    assert spin_until(lambda: diag.pub.get_subscription_count() >= 1)
    diag.publish()
    assert spin_until(lambda: len(got) >= 1)
    st = got[0].status[0]
    assert st.name == "diag_part" and st.hardware_id == "msbs"
    assert st.level == WARN and st.message == "a message"
    assert [(kv.key, kv.value) for kv in st.values] == [
        ("sample", "41"),
        ("voltage", "1.5"),
        ("ok", "false"),
        ("scheduling", "other"),
        ("sent:/x", "3"),
    ]
    assert (got[0].header.stamp.sec, got[0].header.stamp.nanosec) == (12, 345)
    assert flushed == [1]

    # No stamp of its own: the node's clock; the last report says it is the last.
    stamp[0] = None
    diag.final = True
    diag.publish()
    assert spin_until(lambda: len(got) >= 2)
    last = got[1]
    assert last.status[0].values[-1].key == "final_report"
    assert last.status[0].values[-1].value == "true"
    assert last.header.stamp.sec > 1_000_000_000  # the system clock, not (12, 345)
