"""The live_view node (msbs_bringup.live_view_node) as a Foxglove client sees it: a
WebSocket client connects with Foxglove's subprotocol, finds every channel advertised
with its JSON schema, subscribes, and decodes messages that carry the values the loop's
topics were given; decimated to rate_hz, nothing taken for a channel nobody watches."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import wait_until
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection, connect

from msbs import topics
from msbs.params import ParamError
from msbs_bringup.live_params import LIVE_PARAMS

RATE_HZ = 20.0
WAIT_S = 30.0  # generous: discovery on a loaded 2-core machine takes seconds


@contextlib.contextmanager
def spun_live_view(ros_context: Any, **params: object) -> Iterator[Any]:
    """A LiveView with these parameters (port 0: a free port), spun in a thread of its
    own; closed and destroyed on exit."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from msbs_bringup.live_view_node import LiveView

    overrides = [Parameter(name, value=value) for name, value in {"port": 0, **params}.items()]
    node = LiveView(context=ros_context, parameter_overrides=overrides)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    done = threading.Event()

    def spin() -> None:
        while not done.is_set():
            executor.spin_once(timeout_sec=0.02)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        yield node
    finally:
        done.set()
        thread.join(timeout=10)
        node.close()
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()


@pytest.fixture
def live(ros_context: Any) -> Iterator[Any]:
    """A LiveView on a free port (port 0), spun in a thread of its own."""
    with spun_live_view(ros_context, rate_hz=RATE_HZ) as node:
        yield node


class Loop:
    """Publishers of the loop's topics (as the loop nodes publish them), one distinct value
    per field the test checks; step k stamped k ms after a fixed start."""

    T0_NS = 1_700_000_000_000_000_000

    def __init__(self, node: Any) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped

        from msbs_bringup.live_view_node import BALANCE_WRENCH
        from msbs_graph.qos import diagnostics_qos, publisher_qos
        from msbs_interfaces.msg import (
            CoilCommand,
            CoilCurrent,
            DisturbanceEstimate,
            PlantState,
            PositionMeasurement,
        )

        q = publisher_qos()
        self.pubs = {
            topics.STATE: node.create_publisher(PlantState, topics.STATE, q),
            topics.POSITION: node.create_publisher(PositionMeasurement, topics.POSITION, q),
            topics.CURRENT: node.create_publisher(CoilCurrent, topics.CURRENT, q),
            topics.ESTIMATE: node.create_publisher(DisturbanceEstimate, topics.ESTIMATE, q),
            topics.COMMAND: node.create_publisher(CoilCommand, topics.COMMAND, q),
            BALANCE_WRENCH: node.create_publisher(WrenchStamped, BALANCE_WRENCH, q),
            topics.DIAGNOSTICS: node.create_publisher(
                DiagnosticArray, topics.DIAGNOSTICS, diagnostics_qos()
            ),
        }
        self.types = {
            topics.STATE: PlantState,
            topics.POSITION: PositionMeasurement,
            topics.CURRENT: CoilCurrent,
            topics.ESTIMATE: DisturbanceEstimate,
            topics.COMMAND: CoilCommand,
            BALANCE_WRENCH: WrenchStamped,
        }
        self.wrench_topic = BALANCE_WRENCH
        self.k = 0

    def _stamp(self, msg: Any, k: int) -> None:
        ns = self.T0_NS + k * 1_000_000
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)

    def publish(self) -> int:
        """One step of every loop topic (and a wrench, and every 50th step a diagnostics
        report); the step published."""
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        k = self.k
        self.k += 1
        m: Any = self.types[topics.STATE]()
        self._stamp(m, k)
        m.step, m.position, m.velocity = k, 0.0123, -0.5
        m.current, m.voltage, m.disturbance = 2.5, 3.5, 0.456
        m.in_gap = True
        self.pubs[topics.STATE].publish(m)
        m = self.types[topics.POSITION]()
        self._stamp(m, k)
        m.sample_index, m.position, m.valid = k, math.nan, False  # an invalid sample
        self.pubs[topics.POSITION].publish(m)
        m = self.types[topics.CURRENT]()
        self._stamp(m, k)
        m.sample_index, m.current, m.valid = k, 2.25, True
        self.pubs[topics.CURRENT].publish(m)
        m = self.types[topics.ESTIMATE]()
        self._stamp(m, k)
        m.sample_index, m.estimator, m.disturbance_estimate, m.valid = k, "td", 0.44, True
        self.pubs[topics.ESTIMATE].publish(m)
        m = self.types[topics.COMMAND]()
        self._stamp(m, k)
        m.sample_index, m.voltage, m.target, m.compensation_mode = k, -1.75, 0.01, 1
        self.pubs[topics.COMMAND].publish(m)
        m = self.types[self.wrench_topic]()
        self._stamp(m, k)
        m.wrench.force.x = 1.25
        self.pubs[self.wrench_topic].publish(m)
        if k % 50 == 0:
            d = DiagnosticArray()
            self._stamp(d, k)
            d.status = [
                DiagnosticStatus(
                    level=DiagnosticStatus.WARN,
                    name="controller: loop",
                    message="late",
                    hardware_id="msbs",
                    values=[KeyValue(key="late_commands", value="3")],
                )
            ]
            self.pubs[topics.DIAGNOSTICS].publish(d)
        return k


def _recv_json(ws: ClientConnection, timeout: float) -> dict[str, Any]:
    msg = ws.recv(timeout=timeout)
    assert isinstance(msg, str), msg
    return json.loads(msg)  # type: ignore[no-any-return]


def _advertised(ws: ClientConnection, want: int) -> dict[str, dict[str, Any]]:
    """topic -> its advertised channel, once `want` channels were advertised."""
    channels: dict[str, dict[str, Any]] = {}
    deadline = time.monotonic() + WAIT_S
    while len(channels) < want:
        op = _recv_json(ws, max(deadline - time.monotonic(), 0.01))
        if op["op"] == "advertise":
            channels.update({c["topic"]: c for c in op["channels"]})
    return channels


def _message_data(raw: bytes) -> tuple[int, int, dict[str, Any]]:
    """Foxglove's binary messageData: opcode 1, subscription id (u32), log time (u64 ns),
    the payload (here JSON)."""
    assert raw[0] == 1, raw[:1]
    sub, log_ns = struct.unpack_from("<IQ", raw, 1)
    return sub, log_ns, json.loads(raw[13:])


def test_live_view_serves_the_loop_topics_decoded_and_decimated(live: Any, make_node: Any) -> None:
    from msbs_bringup import live_view_node as lv

    loop = Loop(make_node("fake_loop"))
    url = f"ws://127.0.0.1:{live.port}"
    # This SDK speaks the protocol under its new name only (module docstring).
    with pytest.raises(InvalidStatus):
        connect(url, subprotocols=["foxglove.websocket.v1"], open_timeout=WAIT_S).close()
    with connect(url, subprotocols=[lv.SUBPROTOCOL], open_timeout=WAIT_S) as ws:
        assert ws.subprotocol == lv.SUBPROTOCOL
        info = _recv_json(ws, WAIT_S)
        assert info["op"] == "serverInfo" and info["name"] == "msbs live view"
        want = {t for t, _ in lv.SOURCES} | {lv.DEVIATION, topics.DIAGNOSTICS}
        channels = _advertised(ws, len(want))
        assert set(channels) == want
        for topic, cls in lv.SOURCES:
            ch = channels[topic]
            assert (ch["encoding"], ch["schemaEncoding"]) == ("json", "jsonschema")
            assert json.loads(ch["schema"]) == lv.json_schema(cls)
            pkg, name = ch["schemaName"].split("/msg/")
            assert name == cls.__name__ and pkg == cls.__module__.split(".")[0]
        assert channels[topics.DIAGNOSTICS]["schemaName"] == "diagnostic_msgs/msg/DiagnosticArray"
        assert "deviation" in json.loads(channels[lv.DEVIATION]["schema"])["properties"]

        # Before anyone subscribed: no reader of any loop topic, nothing sent.
        for _ in range(20):
            loop.publish()
        assert sum(live.counts().values()) == 0
        assert all(s.input is None for s in live.sources.values())

        by_sub = _subscribe(ws, channels)
        got: dict[str, list[tuple[int, dict[str, Any]]]] = {t: [] for t in want}
        deadline = time.monotonic() + WAIT_S
        while not all(got.values()) and time.monotonic() < deadline:
            loop.publish()
            try:
                raw = ws.recv(timeout=0.002)
            except TimeoutError:
                continue
            if isinstance(raw, bytes):
                sub, log_ns, msg = _message_data(raw)
                got[by_sub[sub]].append((log_ns, msg))
        assert all(got.values()), {t: len(v) for t, v in got.items()}

        def last(topic: str) -> dict[str, Any]:
            return got[topic][-1][1]

        state = last(topics.STATE)
        assert state["position"] == 0.0123 and state["disturbance"] == 0.456
        assert state["voltage"] == 3.5 and state["in_gap"] is True
        assert last(topics.POSITION)["position"] is None  # NaN: JSON has none
        assert last(topics.POSITION)["valid"] is False
        assert last(topics.CURRENT)["current"] == 2.25
        est = last(topics.ESTIMATE)
        assert est["disturbance_estimate"] == 0.44 and est["estimator"] == "td"
        cmd = last(topics.COMMAND)
        assert cmd["target"] == 0.01 and cmd["voltage"] == -1.75
        assert last(loop.wrench_topic)["wrench"]["force"]["x"] == 1.25
        dev = last(lv.DEVIATION)
        assert dev["position_source"] == "plant state"
        assert dev["deviation"] == pytest.approx(0.0123 - 0.01)
        diag = last(topics.DIAGNOSTICS)["status"][0]
        assert (diag["level"], diag["name"], diag["message"]) == (1, "controller: loop", "late")
        assert diag["values"] == [{"key": "late_commands", "value": "3"}]
        # Logged at the message's own stamp: truth and estimate of one step line up.
        for topic in (topics.STATE, topics.ESTIMATE, topics.COMMAND):
            for log_ns, msg in got[topic]:
                st = msg["header"]["stamp"]
                assert log_ns == st["sec"] * 1_000_000_000 + st["nanosec"]
                assert log_ns >= Loop.T0_NS

        # Decimated: over a window of publishing as fast as this thread can, each channel
        # carries at most rate_hz a second (one per tick), far fewer than were published.
        # Judged on the node's own count of what it sent over the window (on its steady
        # clock it cannot tick faster than rate_hz), not on when messages reached this
        # client: on a loaded machine the client reads a backlog late, in a burst. The
        # window lasts 1 s and until a few ticks sent (the spin thread may be starved).
        first_k = loop.k
        sent0 = live.counts()[topics.STATE]
        start = time.monotonic()
        deadline = start + WAIT_S
        while time.monotonic() - start < 1.0 or (
            live.counts()[topics.STATE] - sent0 < 3 and time.monotonic() < deadline
        ):
            loop.publish()
            try:
                raw = ws.recv(timeout=0.0005)
            except TimeoutError:
                continue
            if isinstance(raw, bytes):
                sub, log_ns, msg = _message_data(raw)
                got[by_sub[sub]].append((log_ns, msg))
        sent = live.counts()[topics.STATE] - sent0
        window = time.monotonic() - start
        published = loop.k - first_k
        assert 3 <= sent <= RATE_HZ * window + 2, (sent, window)
        assert sent < published / 5, (sent, published)
        # Drain what the ticks sent: every message the client got for a channel is one
        # the node sent (the node's count bounds the client's).
        end = time.monotonic() + WAIT_S
        while len(got[topics.STATE]) < live.counts()[topics.STATE] and time.monotonic() < end:
            try:
                raw = ws.recv(timeout=0.05)
            except TimeoutError:
                continue
            if isinstance(raw, bytes):
                sub, log_ns, msg = _message_data(raw)
                got[by_sub[sub]].append((log_ns, msg))
        assert len(got[topics.STATE]) <= live.counts()[topics.STATE]
        # In tick order, the newest each tick: one writer's samples reach a best-effort
        # reader in its publication order (an older one is dropped), so never an older one.
        steps = [m["step"] for _, m in got[topics.STATE]]
        assert steps == sorted(steps)  # the newest each tick, never an older one
        assert loop.pubs[topics.STATE].get_subscription_count() == 1
    # The client gone, the readers go: the loop's writers have nobody to send to.
    assert wait_until(lambda: all(s.input is None for s in live.sources.values()), WAIT_S)
    assert wait_until(
        lambda: all(loop.pubs[t].get_subscription_count() == 0 for t, _ in lv.SOURCES), WAIT_S
    )


def test_a_busy_port_and_a_bad_rate_are_refused_by_name(live: Any, ros_context: Any) -> None:
    from rclpy.parameter import Parameter

    from msbs_bringup.live_view_node import LiveView

    with pytest.raises(ParamError, match=rf"cannot serve on 127\.0\.0\.1:{live.port}"):
        LiveView(context=ros_context, parameter_overrides=[Parameter("port", value=live.port)])
    with pytest.raises(ParamError, match="rate_hz"):
        LiveView(context=ros_context, parameter_overrides=[Parameter("rate_hz", value=5000.0)])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _connect(url: str, proc: subprocess.Popen[str], timeout_s: float) -> ClientConnection:
    """Connect once the run's live view listens (it starts with the graph)."""
    from msbs_bringup.live_view_node import SUBPROTOCOL

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return connect(url, subprotocols=[SUBPROTOCOL], open_timeout=5)
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise
            time.sleep(0.1)  # not yet listening: poll again (bounded above)


@dataclasses.dataclass
class LiveRun:
    """What `run_with_live` saw: the run's exit code and output, every message of the
    channels subscribed (topic -> [(log time ns, message)]), and when the subscription
    went out and the connection closed [monotonic s]."""

    code: int
    stdout: str
    stderr: str
    got: dict[str, list[tuple[int, dict[str, Any]]]]
    subscribed: float
    closed: float


def _subscribe(ws: ClientConnection, channels: dict[str, dict[str, Any]]) -> dict[int, str]:
    """Subscribe to `channels` (topic -> advertised channel); subscription id -> topic."""
    by_sub = dict(enumerate(channels, start=1))
    subs = [{"id": i, "channelId": channels[t]["id"]} for i, t in by_sub.items()]
    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
    return by_sub


def run_with_live(argv: list[str], channels: int, watch: tuple[str, ...] | None) -> LiveRun:
    """`msbs run *argv --live PORT` (a free port): once its `channels` channels are
    advertised, subscribe to those of `watch` (None: every one) and take every message
    until the run stops its nodes (the live view closes the connection)."""
    port = _free_port()
    cmd = [sys.executable, "-m", "msbs_bringup.cli", "run", *argv, "--live", str(port)]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    got: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    subscribed = closed = 0.0
    stdout = stderr = ""
    try:
        with _connect(f"ws://127.0.0.1:{port}", proc, 120.0) as ws:
            _recv_json(ws, WAIT_S)  # serverInfo
            advertised = _advertised(ws, channels)
            chosen = {t: c for t, c in advertised.items() if watch is None or t in watch}
            by_sub = _subscribe(ws, chosen)
            got = {t: [] for t in chosen}
            subscribed = closed = time.monotonic()
            deadline = subscribed + 300
            while time.monotonic() < deadline:
                try:
                    raw = ws.recv(timeout=1.0)
                except TimeoutError:
                    continue
                except ConnectionClosed:
                    closed = time.monotonic()
                    break
                if isinstance(raw, bytes):
                    sub, log_ns, msg = _message_data(raw)
                    got[by_sub[sub]].append((log_ns, msg))
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return LiveRun(proc.returncode, stdout, stderr, got, subscribed, closed)


def test_msbs_run_live_serves_the_running_loops_values(tmp_path: Path) -> None:
    """`msbs run --live` (lockstep, with a bag): every plant state and estimate the live
    view sent is the one the loop published for that step, field for field (the bag)."""
    import msbs_bag as bag

    out = tmp_path / "run"
    argv = ["--json", "--quiet", "--lockstep", "--set", "lockstep_timeout=60"]
    argv += ["--duration", "2", "--bag", str(out)]
    ran = run_with_live(argv, 8, (topics.STATE, topics.ESTIMATE))
    got, stdout, stderr = ran.got, ran.stdout, ran.stderr
    subscribed, closed = ran.subscribed, ran.closed
    assert ran.code == 0, stderr[-3000:]
    summary = json.loads(stdout)
    assert summary["exit_codes"]["live_view"] == 0
    assert all(got.values()), {t: len(v) for t, v in got.items()}
    series = bag.read_series(out, [topics.STATE, topics.ESTIMATE])
    state = series[topics.STATE]
    at = {int(k): i for i, k in enumerate(state["step"])}
    for log_ns, msg in got[topics.STATE]:
        i = at[msg["step"]]
        assert log_ns == int(state["stamp_ns"][i])  # lockstep: the step's sim time
        for field in ("position", "velocity", "current", "voltage", "disturbance"):
            assert msg[field] == float(state[field][i]), (field, msg["step"])
    est = series[topics.ESTIMATE]
    at = {int(k): i for i, k in enumerate(est["sample_index"])}
    for _log_ns, msg in got[topics.ESTIMATE]:
        i = at[msg["sample_index"]]
        assert msg["disturbance_estimate"] == float(est["disturbance_estimate"][i])
    # The newest state each tick, never an older one; decimated to the default 50 Hz
    # (however fast the loaded machine ran the lockstep loop): every state that came was
    # sent between the subscription and the connection's close, at most one per tick.
    # Not judged on when they reached this client (a loaded client reads in bursts).
    steps = [m["step"] for _, m in got[topics.STATE]]
    assert steps == sorted(steps) and len(steps) < len(state["step"])
    rate = LIVE_PARAMS["rate_hz"].default
    assert len(steps) <= rate * (closed - subscribed) + 2, (len(steps), closed - subscribed)
