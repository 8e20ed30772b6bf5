"""`live_view` node: the loop's topics as live plots in Foxglove, over the Foxglove
WebSocket protocol (`foxglove-sdk`'s server, ws://127.0.0.1:8765 by default).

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
(1 Hz per node) are passed on whole. What the loop pays is one more best-effort reader
per watched topic, and only while a client subscribes to it: a topic's reader is made
when a client subscribes to its channel and destroyed when none does any more. The
readers are `msbs_graph.endpoints.Polled` inputs of KEEP_LAST(1) on a hidden node no
executor spins (as the recorder's), so the middleware keeps only the newest sample and
nothing is dispatched or decoded per loop message; a best-effort reader never makes a
writer wait or resend. The node runs at normal scheduling, below a real-time loop.
bench/bench_live_view.py measures the loop with and without it (a client watching every
channel).

Times: each message is logged at its header stamp (the instant it refers to; in lockstep
the sim time, as in a lockstep bag), so truth and estimate of one step line up.
Non-finite values (an invalid CCD sample's NaN) are sent as null: JSON has no NaN.
"""

from __future__ import annotations

import importlib
import json
import math
import sys
from collections.abc import Callable, Iterator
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
from msbs_bringup.live_params import LIVE_PARAMS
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
    "LIVE_PARAMS",
    "SOURCES",
    "SUBPROTOCOL",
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
# What the deviation is made of: the position (true, else the CCD's) and the target.
_DEVIATION_INPUTS = frozenset((topics.STATE, topics.POSITION, topics.COMMAND))
# Diagnostics come at 1 Hz from each node, several between two ticks: a queue that holds
# every node's latest (the graph has at most a dozen nodes).
DIAGNOSTICS_DEPTH = 32

# The topics served, in the order of the layout: (topic, message type).
SOURCES: tuple[tuple[str, type], ...] = (
    (topics.STATE, PlantState),
    (topics.POSITION, PositionMeasurement),
    (topics.CURRENT, CoilCurrent),
    (topics.ESTIMATE, DisturbanceEstimate),
    (topics.COMMAND, CoilCommand),
    (BALANCE_WRENCH, WrenchStamped),
)

_INTEGERS = frozenset(
    {"byte", "octet", "char", "uint8", "int8", "uint16", "int16"}
    | {"uint32", "int32", "uint64", "int64"}
)
_FLOATS = frozenset(("float", "double"))


def _fields(type_name: str) -> list[tuple[str, Any]]:
    """[(field, primitive name | nested fields)] of 'pkg/Type', in wire order."""
    pkg, name = type_name.split("/")
    cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
    out: list[tuple[str, Any]] = []
    for field, kind in cls.get_fields_and_field_types().items():
        if kind in _INTEGERS or kind in _FLOATS or kind in ("boolean", "string"):
            out.append((field, kind))
        else:
            out.append((field, _fields(kind)))
    return out


def _type_name(msg_type: type) -> str:
    return f"{msg_type.__module__.split('.')[0]}/{msg_type.__name__}"


def _leaf_schema(kind: str) -> dict[str, Any]:
    if kind == "boolean":
        return {"type": "boolean"}
    if kind == "string":
        return {"type": "string"}
    if kind in _INTEGERS:
        return {"type": "integer"}
    # null: a NaN or infinity (an invalid sample), which JSON cannot carry.
    return {"type": ["number", "null"]}


def _object_schema(fields: list[tuple[str, Any]]) -> dict[str, Any]:
    props = {f: _leaf_schema(k) if isinstance(k, str) else _object_schema(k) for f, k in fields}
    return {"type": "object", "properties": props, "required": [f for f, _ in fields]}


def json_schema(msg_type: type) -> dict[str, Any]:
    """The JSON schema of a flat-codec message type (msbs_graph.wire) as the live view
    sends it: the ROS message's own fields and nesting, titled with its ROS type name
    (`msbs_interfaces/msg/PlantState`)."""
    name = _type_name(msg_type)
    pkg, base = name.split("/")
    return {"title": f"{pkg}/msg/{base}", **_object_schema(_fields(name))}


def _clean(v: Any) -> Any:
    if type(v) is float and not math.isfinite(v):
        return None
    return v


def _nest(values: Iterator[Any], fields: list[tuple[str, Any]]) -> dict[str, Any]:
    return {f: _clean(next(values)) if isinstance(k, str) else _nest(values, k) for f, k in fields}


def to_json(msg_type: type) -> Callable[[tuple[Any, ...]], dict[str, Any]]:
    """A function from a wire record of `msg_type` (its flat fields, msbs_graph.wire) to
    the message as a JSON object, nested as the ROS message is; non-finite floats -> None."""
    fields = _fields(_type_name(msg_type))

    def convert(record: tuple[Any, ...]) -> dict[str, Any]:
        return _nest(iter(record), fields)

    return convert


# /diagnostics as diagnostic_msgs/DiagnosticArray is, under its name (Foxglove panels take it).
DIAGNOSTICS_SCHEMA: dict[str, Any] = {
    "title": "diagnostic_msgs/msg/DiagnosticArray",
    "type": "object",
    "properties": {
        "header": _object_schema(_fields("std_msgs/Header")),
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
        "header": _object_schema(_fields("std_msgs/Header")),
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


def _stamp_ns(obj: dict[str, Any]) -> int:
    """The header stamp of a JSON message [ns] (lockstep's step 0 is at 0)."""
    st = obj["header"]["stamp"]
    return int(st["sec"]) * 1_000_000_000 + int(st["nanosec"])


def _latest_qos() -> QoSProfile:
    """A screen needs the newest sample only: BEST_EFFORT (never holds a writer back,
    nothing resent), KEEP_LAST(1) (the middleware replaces, nothing queues)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=1,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


class _Source:
    """One served topic: its channel, its JSON conversion and, while anyone watches it,
    its polled input (`watch`)."""

    __slots__ = ("channel", "convert", "input", "last", "msg_type", "nodes", "sent", "topic")

    def __init__(self, inputs: Node, topic: str, msg_type: type, context: Any) -> None:
        self.nodes = inputs
        self.topic = topic
        self.msg_type = msg_type
        self.input: Polled | None = None
        self.channel = foxglove.Channel(topic, schema=json_schema(msg_type), context=context)
        self.convert = to_json(msg_type)
        self.last: dict[str, Any] | None = None  # the newest message taken
        self.sent = 0

    def watch(self, on: bool) -> None:
        """Have a reader of the topic (on) or none: a topic nobody watches costs its
        writers nothing, not even a best-effort reader to send to."""
        if on and self.input is None:
            self.input = Polled(self.nodes, self.msg_type, self.topic, _latest_qos())
        elif not on and self.input is not None:
            self.nodes.destroy_subscription(self.input.sub)
            self.input, self.last = None, None

    def take(self) -> dict[str, Any] | None:
        """The newest message since the last take, as JSON (also kept as `last`), or None."""
        rec = None if self.input is None else self.input.latest()
        if rec is None:
            return None
        self.last = self.convert(rec)
        return self.last


class LiveView(ProcessMember):
    """The `live_view` node: a Foxglove WebSocket server fed with the newest message of
    each loop topic every 1/rate_hz s (the module docstring has the details)."""

    TABLE = LIVE_PARAMS

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("live_view", **node_kwargs)
        try:
            self.params = NodeParameters(
                self, LIVE_PARAMS, fixed=("port", "host"), apply=self._apply
            )
            host, port = str(self.params["host"]), int(self.params["port"])
            # Its own Foxglove context: the channels reach this server only, so two live
            # views in one process (tests) never mix.
            self.fox = foxglove.Context()
            try:
                self.server = foxglove.start_server(
                    name="msbs live view", host=host, port=port, context=self.fox
                )
            except Exception as exc:  # the SDK raises a bare RuntimeError (port in use)
                raise ParamError(
                    f"live_view: cannot serve on {host}:{port}: {exc} (another live view "
                    "or Foxglove bridge on that port? choose one with -p port:=N, 0 for any)"
                ) from None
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
        self.sources = {t: _Source(self._inputs, t, cls, self.fox) for t, cls in SOURCES}
        self.deviation = foxglove.Channel(DEVIATION, schema=DEVIATION_SCHEMA, context=self.fox)
        self.deviation_sent = 0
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
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self._make_timer()
        self.get_logger().info(
            f"serving {len(self.sources) + 2} channels on ws://{host}:{self.server.port} "
            f"({SUBPROTOCOL}) at {self.params['rate_hz']:g} Hz each"
        )

    @property
    def port(self) -> int:
        """The TCP port the server listens on (the one chosen when `port` is 0)."""
        return int(self.server.port)

    def _make_timer(self) -> Any:
        # Steady clock: with use_sim_time a ROS-time timer would stall while /clock does.
        period = 1.0 / float(self.params["rate_hz"])
        return self.create_timer(period, self.tick, clock=self._steady)

    def _apply(self, changed: set[str]) -> None:
        if "rate_hz" in changed:
            self._timer.cancel()
            self.destroy_timer(self._timer)
            self._timer = self._make_timer()

    def tick(self) -> int:
        """Send the newest message of each watched topic that has a new one, the
        deviation and any diagnostics that came; returns how many messages were sent.
        A topic's reader exists while a client subscribes to its channel (or to the
        deviation, which is made of the position and the command)."""
        sent = 0
        deviation = self.deviation.has_sinks()
        for topic, src in self.sources.items():
            shown = src.channel.has_sinks()
            src.watch(shown or (deviation and topic in _DEVIATION_INPUTS))
            msg = src.take()
            if msg is None or not shown:
                continue
            src.channel.log(_dumps(msg), log_time=_stamp_ns(msg))
            src.sent += 1
            sent += 1
        if deviation:
            sent += self._send_deviation()
        while (got := self._diag_in.take_serialized()) is not None:
            if not self.diagnostics.has_sinks():
                continue  # drained, so a client that subscribes later gets fresh reports
            try:
                msg = _diagnostics_json(deserialize_message(got[0], DiagnosticArray))
            except Exception as exc:  # a malformed report must not stop the view
                self.get_logger().warning(f"skipped a malformed /diagnostics message: {exc}")
                continue
            self.diagnostics.log(_dumps(msg), log_time=_stamp_ns(msg))
            self.diagnostics_sent += 1
            sent += 1
        return sent

    def _send_deviation(self) -> int:
        """x - r from the newest position (the plant's true state, else the CCD sample,
        as on a rig) and the newest command's target."""
        pos, source = self.sources[topics.STATE].last, "plant state"
        if pos is None:
            pos, source = self.sources[topics.POSITION].last, "CCD sample"
        cmd = self.sources[topics.COMMAND].last
        if pos is None or cmd is None:
            return 0
        x, r = pos["position"], cmd["target"]
        msg = {
            "header": pos["header"],
            "deviation": None if x is None or r is None else x - r,
            "position": x,
            "target": r,
            "position_source": source,
        }
        self.deviation.log(_dumps(msg), log_time=_stamp_ns(msg))
        self.deviation_sent += 1
        return 1

    def counts(self) -> dict[str, int]:
        """Messages sent so far, by channel."""
        out = {t: s.sent for t, s in self.sources.items()}
        out[DEVIATION] = self.deviation_sent
        out[topics.DIAGNOSTICS] = self.diagnostics_sent
        return out

    def close(self) -> None:
        """Stop the server (its clients are disconnected) and log what was sent."""
        self._timer.cancel()
        self.server.stop()
        text = ", ".join(f"{t}={n}" for t, n in self.counts().items())
        self.get_logger().info(f"live view stopped; sent {text}")

    def destroy_node(self) -> None:
        """Destroy the hidden input node too."""
        self._inputs.destroy_node()
        super().destroy_node()


def _dumps(obj: dict[str, Any]) -> bytes:
    # allow_nan=False: a NaN that slipped past _clean fails here, not in the client.
    return json.dumps(obj, allow_nan=False, separators=(",", ":")).encode()


def main(args: list[str] | None = None) -> int:
    """Serve until SIGINT/SIGTERM; 0, or 2 if the parameters or the port were refused (the
    one process main, msbs_graph.process)."""
    return main_for(LiveView, args)


if __name__ == "__main__":
    sys.exit(main())
