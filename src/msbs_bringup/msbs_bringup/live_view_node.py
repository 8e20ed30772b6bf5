"""`live_view` node: the loop's topics as live plots in Foxglove, over the Foxglove
WebSocket protocol (`foxglove-sdk`'s server, ws://127.0.0.1:8765 by default). With
`dof:=6` it serves the 6-DOF loop's topics instead (msbs_bringup.live_dof6: /msbs/sixdof/*,
every axis's deviation); what follows holds for both.

It can join any msbs graph (`msbs run --live` starts it; `ros2 run msbs_bringup live_view`
next to a running graph works as well) and serves, as JSON channels with a JSON schema
each (docs/live-view.md):

- the loop's topics under their ROS names, each message as the ROS message itself (the
  same field names and nesting, `header.stamp` included, so the paths of a bag layout
  apply): /msbs/plant/state (true position, the disturbance applied, current, voltage),
  /msbs/ccd/position, /msbs/coil/current, /msbs/estimator/disturbance (the estimate),
  /msbs/controller/command (target, voltage), /msbs/balance/wrench;
- /msbs/live/deviation: the position's deviation from the target (x - r; from the CCD
  sample where no plant state is published, as on a rig);
- /diagnostics: every node's reports, in the structure of diagnostic_msgs/DiagnosticArray
  (and under that schema name, which Foxglove's diagnostics panels take).

Decimated to a screen's rate (`rate_hz`): a timer takes the newest message of each topic
and sends it, so each channel carries at most `rate_hz` messages a second; diagnostics
(1 Hz per node) are passed on whole. As it stops, while a client watches /diagnostics, the
view waits (at most FINAL_REPORTS_WAIT_S) for the final report (`final_report: true`,
msbs_graph.shutdown) of every node it heard from and forwards it: the runner stops the
live view with the nodes, and those reports (the counts of the whole run) come as the
nodes close, after their last periodic one. What the loop pays is one more best-effort reader
per watched topic, and only while a client subscribes to it: a topic's reader is made
when a client subscribes to its channel and destroyed when none does any more. The
readers are `msbs_graph.endpoints.Polled` inputs of KEEP_LAST(1) on a hidden node no
executor spins (as the recorder's), so the middleware keeps only the newest sample and
nothing is dispatched or decoded per loop message; a best-effort reader never makes a
writer wait or resend. A loop topic that a composed loop process traces (msbs_graph.trace)
is taken from the trace's 20 ms batches instead (msbs_bringup.live_feed), so watching never
makes the 2 kHz loop write a message to DDS it would not have written. The node runs at
normal scheduling, in a process of its own, below a real-time loop.
bench/bench_live_view.py measures the loop with and without it (a client watching every
channel).

Times: each message is logged at its header stamp (the instant it refers to; in lockstep
the sim time, as in a lockstep bag), so truth and estimate of one step line up.
Non-finite values (an invalid CCD sample's NaN) are sent as null: JSON has no NaN.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Mapping
from typing import Any

import foxglove
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from msbs import topics
from msbs.params import ParamError
from msbs_bringup import live_dof6
from msbs_bringup.live_feed import TraceFeed
from msbs_bringup.live_json import (
    Derived,
    JsonMsg,
    View,
    dumps,
    header_schema,
    json_schema,
    stamp_ns,
    to_json,
)
from msbs_bringup.live_params import LIVE_PARAMS
from msbs_graph import wire
from msbs_graph.endpoints import Polled
from msbs_graph.parameters import NodeParameters
from msbs_graph.process import main_for
from msbs_graph.shutdown import ProcessMember
from msbs_interfaces.msg import (
    CoilCommand,
    CoilCurrent,
    DisturbanceEstimate,
    PlantState,
    PositionMeasurement,
)

__all__ = [
    "BALANCE_WRENCH",
    "DEVIATION",
    "DEVIATION_SCHEMA",
    "DIAGNOSTICS_DEPTH",
    "DIAGNOSTICS_SCHEMA",
    "FINAL_REPORTS_WAIT_S",
    "LIVE_PARAMS",
    "ONE_AXIS",
    "SOURCES",
    "SUBPROTOCOL",
    "VIEWS",
    "LiveView",
    "json_schema",
    "main",
    "to_json",
]

# What Foxglove's WebSocket protocol is called in the handshake by this SDK (0.30):
# `foxglove.sdk.v1`, the protocol once named `foxglove.websocket.v1` (same messages; a
# client offering only the old name is refused with HTTP 400).
SUBPROTOCOL = "foxglove.sdk.v1"
DEVIATION = "/msbs/live/deviation"
BALANCE_WRENCH = "/msbs/balance/wrench"
# Diagnostics come at 1 Hz from each node, several between two ticks: a queue that holds
# every node's latest (the graph has at most a dozen nodes).
DIAGNOSTICS_DEPTH = 32
# As it stops, how long the view waits at most for the final reports of the nodes it heard
# from. A node sends its final report once the readers of its outlets acknowledged all it
# sent (up to FINAL_ACK_WAIT_S per outlet, and a composed process closes its nodes one
# after another), so a late one can come after this and is not forwarded (the bag and the
# runner still get it). 3 s leaves the server's stop and rclpy's teardown 2 s of the
# runners' SIGINT grace (5 s in run_dof6 and run_dof6_realtime, run_graph's GRACE_S 10 s):
# a view that overran it would be stopped with SIGTERM and fail its run.
FINAL_REPORTS_WAIT_S = 3.0
# How often the view polls /diagnostics while it waits for them [s].
_FINAL_POLL_S = 0.02
# How long the server is given to write what was sent before it stops [s] (close).
_SEND_GRACE_S = 0.3
# The key value a node's last report carries (msbs_graph.diagnostics).
_FINAL_REPORT = {"key": "final_report", "value": "true"}

# The topics served, in the order of the layout: (topic, message type).
SOURCES: tuple[tuple[str, type], ...] = (
    (topics.STATE, PlantState),
    (topics.POSITION, PositionMeasurement),
    (topics.CURRENT, CoilCurrent),
    (topics.ESTIMATE, DisturbanceEstimate),
    (topics.COMMAND, CoilCommand),
    (BALANCE_WRENCH, WrenchStamped),
)


# /diagnostics as diagnostic_msgs/DiagnosticArray is, under its name (Foxglove panels take it).
DIAGNOSTICS_SCHEMA: dict[str, Any] = {
    "title": "diagnostic_msgs/msg/DiagnosticArray",
    "type": "object",
    "properties": {
        "header": header_schema(),
        "status": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "level": {"type": "integer"},
                    "name": {"type": "string"},
                    "message": {"type": "string"},
                    "hardware_id": {"type": "string"},
                    "values": {
                        "type": "array",
                        "items": {
                            "type": "object",
                            "properties": {
                                "key": {"type": "string"},
                                "value": {"type": "string"},
                            },
                            "required": ["key", "value"],
                        },
                    },
                },
                "required": ["level", "name", "message", "hardware_id", "values"],
            },
        },
    },
    "required": ["header", "status"],
}

# /msbs/live/deviation: x - r with what it was made of.
DEVIATION_SCHEMA: dict[str, Any] = {
    "title": "msbs/live/Deviation",
    "type": "object",
    "properties": {
        "header": header_schema(),
        "deviation": {"type": ["number", "null"], "description": "x - r [m]"},
        "position": {"type": ["number", "null"], "description": "x [m]"},
        "target": {"type": ["number", "null"], "description": "r [m]"},
        "position_source": {"type": "string", "enum": ["plant state", "CCD sample"]},
    },
    "required": ["header", "deviation", "position", "target", "position_source"],
}


def _diagnostics_json(msg: Any) -> dict[str, Any]:
    return {
        "header": {
            "stamp": {"sec": msg.header.stamp.sec, "nanosec": msg.header.stamp.nanosec},
            "frame_id": msg.header.frame_id,
        },
        "status": [
            {
                # rclpy gives a `byte` field as one byte of bytes
                "level": s.level[0] if isinstance(s.level, bytes) else int(s.level),
                "name": s.name,
                "message": s.message,
                "hardware_id": s.hardware_id,
                "values": [{"key": kv.key, "value": kv.value} for kv in s.values],
            }
            for s in msg.status
        ],
    }


def _deviation(last: Mapping[str, JsonMsg | None]) -> JsonMsg | None:
    """x - r from the newest position (the plant's true state, else the CCD sample, as
    on a rig) and the newest command's target."""
    pos, source = last[topics.STATE], "plant state"
    if pos is None:
        pos, source = last[topics.POSITION], "CCD sample"
    cmd = last[topics.COMMAND]
    if pos is None or cmd is None:
        return None
    x, r = pos["position"], cmd["target"]
    return {
        "header": pos["header"],
        "deviation": None if x is None or r is None else x - r,
        "position": x,
        "target": r,
        "position_source": source,
    }


# The one-axis loop's view (dof 1) and the 6-DOF loop's (dof 6).
ONE_AXIS = View(
    "one-axis",
    SOURCES,
    (
        Derived(
            DEVIATION,
            DEVIATION_SCHEMA,
            frozenset((topics.STATE, topics.POSITION, topics.COMMAND)),
            _deviation,
        ),
    ),
)
VIEWS: dict[int, View] = {1: ONE_AXIS, 6: live_dof6.VIEW}


def _latest_qos() -> QoSProfile:
    """A screen needs the newest sample only: BEST_EFFORT (never holds a writer back,
    nothing resent), KEEP_LAST(1) (the middleware replaces, nothing queues)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=1,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


# The topics a composed loop process may trace (msbs_graph.trace): taken from its batches.
_TRACEABLE = frozenset((*topics.LOOP_TOPICS, *topics.SIXDOF_LOOP_TOPICS))


class _Source:
    """One served topic: its channel, its JSON conversion and, while anyone watches it and
    the loop trace does not carry it, its polled input (`watch`)."""

    __slots__ = (
        "channel",
        "convert",
        "input",
        "last",
        "msg_type",
        "nodes",
        "sent",
        "topic",
        "traced",
        "unpack",
    )

    def __init__(self, inputs: Node, topic: str, msg_type: type, context: Any) -> None:
        self.nodes = inputs
        self.topic = topic
        self.msg_type = msg_type
        self.input: Polled | None = None
        self.channel = foxglove.Channel(topic, schema=json_schema(msg_type), context=context)
        self.convert = to_json(msg_type)
        self.unpack = wire.codec(msg_type).unpack
        self.last: JsonMsg | None = None  # the newest message taken
        self.sent = 0
        self.traced = 0  # messages taken from the loop trace

    def watch(self, on: bool) -> None:
        """Have a reader of the topic (on) or none: a topic nobody watches costs its
        writers nothing, not even a best-effort reader to send to."""
        if on and self.input is None:
            self.input = Polled(self.nodes, self.msg_type, self.topic, _latest_qos())
        elif not on and self.input is not None:
            self.nodes.destroy_subscription(self.input.sub)
            self.input = None

    def take(self, feed: TraceFeed) -> JsonMsg | None:
        """The newest message since the last take (from the loop trace, else the topic's
        reader), as JSON (also kept as `last`), or None."""
        raw = feed.take(self.topic)
        rec = None
        if raw is not None:
            try:
                rec = self.unpack(raw)
                self.traced += 1
            except wire.WireError:
                rec = None  # a screen skips it
        elif self.input is not None:
            rec = self.input.latest()
        if rec is None:
            return None
        self.last = self.convert(rec)
        return self.last


class LiveView(ProcessMember):
    """The `live_view` node: a Foxglove WebSocket server fed with the newest message of
    each loop topic every 1/rate_hz s (the module docstring has the details); `dof`
    chooses the loop (VIEWS)."""

    TABLE = LIVE_PARAMS

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("live_view", **node_kwargs)
        try:
            self.params = NodeParameters(
                self, LIVE_PARAMS, fixed=("port", "host", "dof"), apply=self._apply
            )
            dof = int(self.params["dof"])
            if dof not in VIEWS:
                raise ParamError(f"live_view: dof {dof}: 1 (the one-axis loop) or 6 (6-DOF)")
            self.view = VIEWS[dof]
        except ParamError:
            super().destroy_node()  # no half-made node left in the graph
            raise
        # A hidden node that no executor spins holds the inputs: their readers keep the
        # newest sample, nothing is dispatched (as the recorder's, msbs_graph.endpoints).
        self._inputs = Node(
            "_live_view_inputs",
            context=self.context,
            namespace=self.get_namespace(),
            enable_rosout=False,
            start_parameter_services=False,
        )
        # The view's own Foxglove context (its channels reach this server only, so two
        # live views in one process, as in tests, never mix), every channel made before
        # the server starts: a client that connects at once is advertised all of them in
        # one message (a channel added after a client connected was once refused as
        # unknown when it subscribed at once: /diagnostics, seen in a 6-DOF run's log).
        self.fox = foxglove.Context()
        self.sources = {t: _Source(self._inputs, t, cls, self.fox) for t, cls in self.view.sources}
        self.feed = TraceFeed(self._inputs)
        self.derived = {
            d.topic: (d, foxglove.Channel(d.topic, schema=d.schema, context=self.fox))
            for d in self.view.derived
        }
        self.derived_sent = dict.fromkeys(self.derived, 0)
        self._make_diagnostics()
        try:
            self.server = self._serve()
        except ParamError:
            self._inputs.destroy_node()
            super().destroy_node()
            raise
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self._make_timer()
        self.get_logger().info(
            f"serving the {self.view.name} loop: "
            f"{len(self.sources) + len(self.derived) + 1} channels on "
            f"ws://{self.params['host']}:{self.server.port} ({SUBPROTOCOL}) at "
            f"{self.params['rate_hz']:g} Hz each"
        )

    def _serve(self) -> Any:
        """The view's Foxglove server, on `host`:`port` (ParamError if refused)."""
        host, port = str(self.params["host"]), int(self.params["port"])
        try:
            return foxglove.start_server(
                name="msbs live view", host=host, port=port, context=self.fox
            )
        except Exception as exc:  # the SDK raises a bare RuntimeError (port in use)
            raise ParamError(
                f"live_view: cannot serve on {host}:{port}: {exc} (another live view "
                "or Foxglove bridge on that port? choose one with -p port:=N, 0 for any)"
            ) from None

    def _make_diagnostics(self) -> None:
        diag_qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=DIAGNOSTICS_DEPTH,
            reliability=ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.VOLATILE,
        )
        self._diag_in = Polled(
            self._inputs, DiagnosticArray, topics.DIAGNOSTICS, diag_qos, decode=False
        )
        self.diagnostics = foxglove.Channel(
            topics.DIAGNOSTICS, schema=DIAGNOSTICS_SCHEMA, context=self.fox
        )
        self.diagnostics_sent = 0
        # Status name -> whether its final report was forwarded (nodes heard from
        # while a client watched /diagnostics).
        self.reporters: dict[str, bool] = {}

    @property
    def port(self) -> int:
        """The TCP port the server listens on (the one chosen when `port` is 0)."""
        return int(self.server.port)

    @property
    def deviation_sent(self) -> int:
        """Messages sent on the one-axis view's deviation channel."""
        return self.derived_sent.get(DEVIATION, 0)

    def _make_timer(self) -> Any:
        # Steady clock: with use_sim_time a ROS-time timer would stall while /clock does.
        period = 1.0 / float(self.params["rate_hz"])
        return self.create_timer(period, self.tick, clock=self._steady)

    def _apply(self, changed: set[str]) -> None:
        if "rate_hz" in changed:
            self._timer.cancel()
            self.destroy_timer(self._timer)
            self._timer = self._make_timer()

    def _watched(self) -> bool:
        """Whether a client subscribes to any channel."""
        channels = [s.channel for s in self.sources.values()]
        channels += [ch for _, ch in self.derived.values()] + [self.diagnostics]
        return any(ch.has_sinks() for ch in channels)

    def _wanted(self) -> dict[str, bool]:
        """topic -> whether the view needs it now: a client subscribes to its channel, or
        to a derived channel made of it."""
        needed = {t for d, ch in self.derived.values() if ch.has_sinks() for t in d.inputs}
        return {t: s.channel.has_sinks() or t in needed for t, s in self.sources.items()}

    def tick(self) -> int:
        """Send the newest message of each watched topic that has a new one, the derived
        channels and any diagnostics that came; returns how many messages were sent. A
        topic is read while a client subscribes to its channel (or to a derived one made
        of it): from the loop trace where a composed loop process traces it, else by a
        reader of its own (module docstring)."""
        wanted = self._wanted()
        self.feed.update(any(w for t, w in wanted.items() if t in _TRACEABLE))
        sent = 0
        for topic, src in self.sources.items():
            traced = topic in _TRACEABLE and (self.feed.carries(topic) or self.feed.pending())
            src.watch(wanted[topic] and not traced)
            if not wanted[topic]:
                src.last = None
            msg = src.take(self.feed)
            if msg is None or not src.channel.has_sinks():
                continue
            src.channel.log(dumps(msg), log_time=stamp_ns(msg))
            src.sent += 1
            sent += 1
        return sent + self._send_derived() + self._send_diagnostics()

    def _send_derived(self) -> int:
        """Each watched derived channel's message of the newest inputs."""
        sent = 0
        for topic, (d, channel) in self.derived.items():
            if not channel.has_sinks():
                continue
            msg = d.make({t: self.sources[t].last for t in d.inputs})
            if msg is None:
                continue
            channel.log(dumps(msg), log_time=stamp_ns(msg))
            self.derived_sent[topic] += 1
            sent += 1
        return sent

    def _send_diagnostics(self) -> int:
        """Every /diagnostics report that came, while a client watches them (drained
        either way, so a client that subscribes later gets fresh reports)."""
        sent = 0
        while (got := self._diag_in.take_serialized()) is not None:
            if not self.diagnostics.has_sinks():
                continue
            try:
                msg = _diagnostics_json(deserialize_message(got[0], DiagnosticArray))
            except Exception as exc:  # a malformed report must not stop the view
                self.get_logger().warning(f"skipped a malformed /diagnostics message: {exc}")
                continue
            self.diagnostics.log(dumps(msg), log_time=stamp_ns(msg))
            self.diagnostics_sent += 1
            sent += 1
            for st in msg["status"]:
                final = any(kv == _FINAL_REPORT for kv in st["values"])
                self.reporters[st["name"]] = self.reporters.get(st["name"], False) or final
        return sent

    def _await_final_reports(self) -> None:
        """While a client watches /diagnostics: forward what comes until every node heard
        from has sent its final report, or FINAL_REPORTS_WAIT_S passed (a node that was
        lost never sends one; a graph that goes on running sends periodic ones only)."""
        deadline = time.monotonic() + FINAL_REPORTS_WAIT_S
        while self.diagnostics.has_sinks() and time.monotonic() < deadline:
            self._send_diagnostics()
            if all(self.reporters.values()):
                return
            time.sleep(_FINAL_POLL_S)  # polled: the reader is on a node nobody spins

    def counts(self) -> dict[str, int]:
        """Messages sent so far, by channel."""
        out = {t: s.sent for t, s in self.sources.items()}
        out.update(self.derived_sent)
        out[topics.DIAGNOSTICS] = self.diagnostics_sent
        return out

    def traced_counts(self) -> dict[str, int]:
        """Messages taken from the loop trace so far, by topic (msbs_bringup.live_feed)."""
        return {t: s.traced for t, s in self.sources.items()}

    def close(self) -> None:
        """Forward the nodes' final reports (FINAL_REPORTS_WAIT_S), stop the server (its
        clients are disconnected) and log what was sent."""
        self._timer.cancel()
        self._await_final_reports()
        if self._watched():
            # The SDK's server has no flush: stop() drops what its sender task has not
            # written to the socket yet (the last two final reports of a 6-DOF run were
            # lost so); a moment lets it write them.
            time.sleep(_SEND_GRACE_S)
        self.server.stop()
        text = ", ".join(f"{t}={n}" for t, n in self.counts().items())
        traced = ", ".join(f"{t}={n}" for t, n in self.traced_counts().items() if n)
        finals = sum(self.reporters.values())
        self.get_logger().info(
            f"live view stopped; sent {text}; from the loop trace {traced or 'none'}; "
            f"final reports forwarded of {finals} of {len(self.reporters)} nodes"
        )

    def destroy_node(self) -> None:
        """Destroy the hidden input node too."""
        self._inputs.destroy_node()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Serve until SIGINT/SIGTERM; 0, or 2 if the parameters or the port were refused (the
    one process main, msbs_graph.process)."""
    return main_for(LiveView, args)


if __name__ == "__main__":
    sys.exit(main())
