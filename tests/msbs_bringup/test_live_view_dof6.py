"""The 6-DOF live view (`live_view` with dof:=6, msbs_bringup.live_dof6) as a Foxglove client
sees it: `msbs run --dof 6 --lockstep --live` serves every axis, the references and
deviations, the estimates and the ten coil voltages, each value the one the loop recorded
for that step (the run's bag); a composed loop process's topics are taken from its loop
trace, never by a reader of the loop topic; the view writes no loop topic."""

from __future__ import annotations

import json
import math
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import wait_until
from test_live_view import (
    WAIT_S,
    _advertised,
    _message_data,
    _recv_json,
    _subscribe,
    run_with_live,
    spun_live_view,
)
from websockets.sync.client import connect

import msbs_bag as bag
from msbs import topics
from msbs_bag.fields import read_fields
from msbs_bringup.live_dof6 import SOURCES

STATE, POSE, CURRENT = topics.SIXDOF_STATE, topics.SIXDOF_POSE, topics.SIXDOF_CURRENT
ESTIMATE, COMMAND = topics.SIXDOF_ESTIMATE, topics.SIXDOF_COMMAND
DEVIATION = "/msbs/live/sixdof/deviation"
# What each loop channel is checked in, against the bag: (step field, fields).
CHECKED = {
    STATE: (
        "step",
        (
            *("pose.position.x", "pose.position.y", "pose.position.z", "pitch", "yaw"),
            *("voltage", "current", "load_axes"),
        ),
    ),
    POSE: ("sample_index", ("position.x", "position.y", "position.z", "pitch", "yaw")),
    CURRENT: ("sample_index", ("current",)),
    ESTIMATE: ("sample_index", ("estimate", "em_force")),
    COMMAND: ("sample_index", ("voltage", "target", "demand", "achieved")),
}


def _get(msg: dict[str, Any], path: str) -> Any:
    for name in path.split("."):
        msg = msg[name]
    return msg


def _same(sent: Any, recorded: Any) -> bool:
    """A sent JSON value equals the recorded one exactly (null for a NaN)."""
    rec = np.atleast_1d(np.asarray(recorded, dtype=float))
    got = np.atleast_1d(np.asarray([math.nan if v is None else v for v in np.atleast_1d(sent)]))
    return bool(np.array_equal(got.astype(float), rec, equal_nan=True))


def _check_against_bag(got: dict[str, list[Any]], bag_dir: Path) -> dict[str, int]:
    """Every message of each loop channel and of the deviation equals the bag's message
    of its step, field for field; how many were checked per channel."""
    wanted = {t: [key, *fields] for t, (key, fields) in CHECKED.items()}
    recorded = read_fields(bag_dir, wanted)
    checked: dict[str, int] = {}
    for topic, (key, fields) in CHECKED.items():
        rec = recorded[topic]
        at = {int(k): i for i, k in enumerate(rec[key])}
        for _log_ns, msg in got[topic]:
            i = at[msg[key]]
            for f in fields:
                assert _same(_get(msg, f), rec[f][i]), (topic, f, msg[key])
        checked[topic] = len(got[topic])
    state, cmd = recorded[STATE], recorded[COMMAND]
    s_at = {int(k): i for i, k in enumerate(state["step"])}
    c_at = {int(k): i for i, k in enumerate(cmd["sample_index"])}
    paths = ("pose.position.x", "pose.position.y", "pose.position.z", "pitch", "yaw")
    for _log_ns, msg in got[DEVIATION]:
        i, j = s_at[msg["step"]], c_at[msg["target_step"]]
        assert msg["position_source"] == "plant state"
        for a, (axis, path) in enumerate(zip(("x", "y", "z", "pitch", "yaw"), paths, strict=True)):
            x, r = float(state[path][i]), float(cmd["target"][j][a])
            assert msg[axis] == {"position": x, "target": r, "deviation": x - r}, (axis, msg)
    checked[DEVIATION] = len(got[DEVIATION])
    return checked


def _status_key(stamp_ns: int, st: Any) -> tuple[Any, ...]:
    """A /diagnostics status as comparable values (a bag's message or a sent JSON one)."""
    if isinstance(st, dict):
        kv = tuple((v["key"], v["value"]) for v in st["values"])
        return (stamp_ns, st["name"], st["level"], st["message"], st["hardware_id"], kv)
    level = st.level[0] if isinstance(st.level, bytes) else int(st.level)
    kv = tuple((v.key, v.value) for v in st.values)
    return (stamp_ns, st.name, level, st.message, st.hardware_id, kv)


def _check_diagnostics(got: list[tuple[int, dict[str, Any]]], bag_dir: Path) -> set[str]:
    """Every forwarded /diagnostics report after the loop's start is one the bag holds
    (stamp, node, level, message, every key value), logged at its stamp, and every node's
    final report (`final_report: true`, sent as the nodes stop) was forwarded; the nodes."""
    store = bag.typestore()
    recorded = []
    for _t, msgtype, _ns, raw in bag.read_messages(bag_dir, {topics.DIAGNOSTICS}):
        m = store.deserialize_cdr(raw, msgtype)
        stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        recorded += [_status_key(stamp, st) for st in m.status]
    sent = []
    for log_ns, msg in got:
        st = msg["header"]["stamp"]
        assert log_ns == st["sec"] * 1_000_000_000 + st["nanosec"]
        sent += [_status_key(log_ns, s) for s in msg["status"]]
    # A report the bag lacks may only be one from before the loop's start (stamp 0, the
    # sim time: "waiting for ..."), sent before the recorder's reader matched that node
    # (2 of 2 runs at 14:50 forwarded such a report the bag did not hold).
    unrecorded = set(sent) - set(recorded)
    assert sent and all(r[0] == 0 for r in unrecorded), unrecorded
    finals = [r for r in recorded if ("final_report", "true") in r[5]]
    assert {r[1] for r in finals} == {r[1] for r in recorded}, finals  # every node's
    assert not set(finals) - set(sent), [r[:2] for r in set(finals) - set(sent)]
    return {r[1] for r in finals}


def test_msbs_run_dof6_live_serves_every_axis_as_recorded(tmp_path: Path) -> None:
    """A short lockstep 6-DOF run with --live and --bag: every loop channel and the
    deviation arrived, each message equal to the bag's of its step; decimated (fewer than
    the steps, in step order, logged at the step's sim time); the nodes' /diagnostics
    forwarded as the bag holds them, their final reports (sent as the nodes stop, with the
    live view) among them; the run and the live view exited 0."""
    out = tmp_path / "run"
    argv = ["--dof", "6", "--lockstep", "--duration", "0.6", "--json", "--bag", str(out)]
    argv += ["--set", "lockstep_timeout=60"]
    ran = run_with_live(argv, len(SOURCES) + 2, None)  # + the deviation, /diagnostics
    got = ran.got
    assert ran.code == 0, ran.stderr[-3000:]
    codes = json.loads(ran.stdout)["graph"]["exit_codes"]
    assert codes["live_view"] == 0, codes
    missing = [t for t in (*CHECKED, DEVIATION, topics.DIAGNOSTICS) if not got.get(t)]
    assert not missing, {t: len(v) for t, v in got.items()}
    checked = _check_against_bag(got, out)
    nodes = _check_diagnostics(got[topics.DIAGNOSTICS], out)
    assert nodes == set(codes) - {"live_view"}, (nodes, codes)  # every loop node's
    steps = round(0.6 / 0.5e-3)
    for topic, (key, _fields) in CHECKED.items():
        ks = [m[key] for _, m in got[topic]]
        assert ks == sorted(ks) and len(ks) < steps, (topic, len(ks))
        for log_ns, m in got[topic]:
            st = m["header"]["stamp"]
            assert log_ns == st["sec"] * 1_000_000_000 + st["nanosec"]
    assert all(n > 0 for n in checked.values()), checked


def test_msbs_run_dof6_live_in_real_time_reads_the_loop_trace(tmp_path: Path) -> None:
    """A short real-time 6-DOF run (the default layout: the four nodes composed in one
    process) with --live and --bag: every loop channel and the deviation arrived equal to
    the bag's messages of their steps, the live view took each loop topic from the loop
    trace (its own count, logged as it stops: no reader of a loop topic, so the loop wrote
    nothing more to DDS), its CPU is in the run's JSON, and the nodes' diagnostics came
    with the K table's condition number. The run's verdict under load is not judged here
    (tests/graph); the live view's exit code is."""
    out = tmp_path / "run"
    argv = ["--dof", "6", "--duration", "2", "--json", "--bag", str(out)]
    ran = run_with_live(argv, len(SOURCES) + 2, None)
    assert ran.code in (0, 3), ran.stderr[-3000:]
    graph = json.loads(ran.stdout)["graph"]
    assert graph["exit_codes"]["live_view"] == 0, graph["exit_codes"]
    assert graph["compose"] == "all" and graph["cpu_percent"]["live_view"] is not None
    got = ran.got
    missing = [t for t in (*CHECKED, DEVIATION, topics.DIAGNOSTICS) if not got.get(t)]
    assert not missing, {t: len(v) for t, v in got.items()}
    _check_against_bag(got, out)
    logs = Path(re.search(r"node logs in (\S+)", ran.stderr).group(1))  # type: ignore[union-attr]
    stopped = (logs / "live_view.log").read_text().split("from the loop trace", 1)[1]
    traced = {t: int(n) for t, n in re.findall(r"(/[\w/]+)=(\d+)", stopped)}
    for topic in CHECKED:  # every message the client got of it came from the trace
        assert traced.get(topic, 0) >= len(got[topic]) > 0, (topic, stopped)
    reported = {
        kv["key"] for _, d in got[topics.DIAGNOSTICS] for st in d["status"] for kv in st["values"]
    }
    assert "condition_number_max" in reported, reported


@pytest.fixture
def live6(ros_context: Any) -> Iterator[Any]:
    """A 6-DOF LiveView on a free port, spun in a thread of its own."""
    with spun_live_view(ros_context, rate_hz=50.0, dof=6) as node:
        yield node


def test_traced_loop_topics_come_from_the_trace_and_the_view_writes_nothing(
    live6: Any, make_node: Any, ros_context: Any
) -> None:
    """A loop trace in the graph (as a composed loop process sends it) carrying the plant
    state: the view serves the traced state's values, has no reader of the state topic
    (the loop's writer would publish every state to it) and no writer of any topic."""
    from rclpy.serialization import serialize_message

    from msbs_graph.qos import publisher_qos
    from msbs_graph.trace import Tap
    from msbs_interfaces.msg import SixDofPlantState

    writer = make_node("fake_loop").create_publisher(SixDofPlantState, STATE, publisher_qos())
    tap = Tap(ros_context)
    index = tap.index(STATE, SixDofPlantState)
    assert index is not None
    k = 0

    def publish_batch() -> None:
        nonlocal k
        for _ in range(40):  # 20 ms of 2 kHz states in one batch
            m = SixDofPlantState()
            m.step, m.pose.position.x, m.pitch = k, 1e-3 * k, -0.25
            m.voltage = [float(c) + 0.5 for c in range(10)]
            tap.add(index, k, serialize_message(m))
            k += 1
        tap.flush(time.monotonic_ns())

    with connect(f"ws://127.0.0.1:{live6.port}", subprotocols=["foxglove.sdk.v1"]) as ws:
        _recv_json(ws, WAIT_S)
        channels = _advertised(ws, len(SOURCES) + 2)
        by_sub = _subscribe(ws, {STATE: channels[STATE]})
        got: list[dict[str, Any]] = []
        deadline = time.monotonic() + WAIT_S
        while len(got) < 3 and time.monotonic() < deadline:
            publish_batch()
            try:
                raw = ws.recv(timeout=0.02)
            except TimeoutError:
                continue
            if isinstance(raw, bytes):
                sub, _log_ns, msg = _message_data(raw)
                assert by_sub[sub] == STATE
                got.append(msg)
        assert len(got) >= 3, got
        for msg in got:
            assert msg["pose"]["position"]["x"] == 1e-3 * msg["step"]
            assert msg["pitch"] == -0.25 and msg["voltage"] == [c + 0.5 for c in range(10)]
        assert live6.traced_counts()[STATE] >= 3
        assert live6.sources[STATE].input is None  # no reader of the loop topic itself
        assert writer.get_subscription_count() == 0
    view_nodes = [("live_view", "/"), ("_live_view_inputs", "/")]
    for name, ns in view_nodes:
        written = {t for t, _ in live6.get_publisher_names_and_types_by_node(name, ns)}
        assert not written & {t for t, _ in SOURCES}, written
    assert wait_until(lambda: live6.feed.input is None, WAIT_S)  # client gone: no reader
