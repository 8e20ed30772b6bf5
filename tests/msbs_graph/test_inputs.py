"""msbs_graph.inputs: executed and polled inputs (malformed messages dropped and told,
matched writers counted), the sample-index gate with its notes, the position sample."""

from __future__ import annotations

from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from msbs.runtime import sample_index
from msbs_graph.inputs import Inputs, PositionSample, SampleGate
from msbs_graph.notes import WARN
from msbs_graph.wire import WireError, codec
from msbs_interfaces.msg import PositionMeasurement

PACK = codec(PositionMeasurement).pack


def _qos() -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=10,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


def test_an_inlet_passes_records_drops_malformed_ones_and_counts_its_writers(
    make_node: Callable[..., Any], spin_until: Callable[..., bool]
) -> None:
    node = make_node("inputs_part")
    bad: list[tuple[str, Exception]] = []
    inputs = Inputs(node, False, lambda t, e: bad.append((t, e)))
    got: list[Any] = []
    inputs.inlet(PositionMeasurement, "/inputs_test/position", got.append, _qos())
    assert inputs.counts() == {"in:/inputs_test/position": 0}
    pub = make_node("inputs_part_pub").create_publisher(
        PositionMeasurement, "/inputs_test/position", _qos()
    )
    assert spin_until(lambda: inputs.counts()["in:/inputs_test/position"] == 1)
    good = PACK(1, 2, "", 7, 0.012, True)
    pub.publish(good[:-3])  # truncated: dropped, told
    pub.publish(good)
    assert spin_until(lambda: len(got) == 1)
    assert got[0].sample_index == 7 and got[0].position == 0.012
    assert len(bad) == 1 and bad[0][0] == "/inputs_test/position"
    assert isinstance(bad[0][1], WireError)


def test_a_polled_input_lives_on_a_hidden_node_until_destroyed(
    make_node: Callable[..., Any], spin_until: Callable[..., bool]
) -> None:
    node = make_node("inputs_polled")
    inputs = Inputs(node, False, lambda t, e: None)
    polled = inputs.polled(PositionMeasurement, "/inputs_test/polled", _qos())
    hidden = "_inputs_polled_inputs"
    assert hidden in node.get_node_names()
    pub = make_node("inputs_polled_pub").create_publisher(
        PositionMeasurement, "/inputs_test/polled", _qos()
    )
    assert spin_until(lambda: inputs.counts() == {"in:/inputs_test/polled": 1})
    pub.publish(PACK(1, 2, "", 3, 0.01, True))
    taken: list[Any] = []
    assert spin_until(lambda: bool(taken.append(polled.take()) or taken[-1] is not None))
    assert taken[-1].sample_index == 3
    inputs.destroy()
    assert inputs._passive is None
    inputs.destroy()  # twice: nothing left to destroy


def test_the_sample_gate_notes_a_rejection_and_a_resync_and_returns_the_verdict() -> None:
    noted: list[tuple[str, object, str, bytes]] = []

    def note(key: str, value: object, text: str, level: bytes) -> bool:
        noted.append((key, value, text, level))
        return True

    gate = SampleGate(note, 0.0005, resync="the loop starts afresh", rejected="safe output")
    assert gate.gate.max_jump == 2000  # one second of samples
    assert [gate.offer(k, k - 1) for k in (0, 1, 2)] == [sample_index.ACCEPT] * 3
    assert gate.offer(2, 2) is sample_index.DUPLICATE and not noted
    assert gate.offer(100_000, 2) is sample_index.REJECT
    key, value, text, level = noted[-1]
    assert (key, value, level) == ("index", "rejected", WARN)
    assert text == (
        f"rejected sample index 100000: more than 2000 samples ahead of 2 "
        f"(or beyond {sample_index.MAX_INDEX}); safe output"
    )
    assert gate.offer(0, 2) is sample_index.RESYNC
    key, value, text, level = noted[-1]
    assert (key, value, level) == ("index", ("resync", 1), WARN)
    assert text == (
        "sample index went from 2 to 0 (a plant or rig restart): resync, the loop starts afresh"
    )
    assert gate.counts == {"resyncs": 1, "rejected": 1, "duplicates": 1, "late": 0, "skipped": 0}
    # A late sample (one behind a newer one, within 10 ms): dropped and noted, no resync.
    assert [gate.offer(k, k - 1) for k in (1, 2, 3, 4, 5)] == [sample_index.ACCEPT] * 5
    assert gate.gate.late_window == 20
    assert gate.offer(25, 5) is sample_index.ACCEPT and gate.offer(24, 25) is sample_index.LATE
    key, value, text, level = noted[-1]
    assert (key, value, level) == ("index", ("late", 1), WARN)
    assert (
        text
        == "dropped sample index 24: it came after 25 (a second writer's or a reordered sample)"
    )
    assert gate.counts["late"] == 1 and gate.counts["resyncs"] == 1


def test_a_gate_without_a_rejection_consequence_says_none() -> None:
    noted: list[str] = []
    gate = SampleGate(lambda k, v, t, lvl: bool(noted.append(t)), 0.001, resync="x")
    gate.offer(0, -1)
    gate.offer(10_000, 0)
    assert noted[-1].endswith(f"(or beyond {sample_index.MAX_INDEX})")


def test_the_position_sample_holds_the_sample_and_stamps_the_node() -> None:
    node = SimpleNamespace(stamp=(0, 0))
    pos = PositionSample(node)
    assert (pos.y, pos.ok, pos.k) == (0.0, False, -1)
    msg = SimpleNamespace(
        position=0.0121, valid=True, sample_index=42, stamp_sec=5, stamp_nanosec=600
    )
    pos.take(msg)
    assert (pos.y, pos.ok, pos.k) == (0.0121, True, 42)
    assert node.stamp == (5, 600)
