"""LoopNode: the base of every msbs loop node.

A node subclasses `LoopNode`, names its ParamTable and fixed parameters, and gets
validated run-time parameter changes, counted publishers, executed, polled and
lockstep-sequenced inputs (msbs.loop.lockstep), a 1 Hz /diagnostics report, readiness
reports and a clean shutdown."""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Mapping
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import QoSProfile

from msbs.loop import lockstep
from msbs.params import ParamTable, Value
from msbs.runtime.timing import Ticker
from msbs.topics import DIAGNOSTICS
from msbs_graph import wire
from msbs_graph.endpoints import Outlet, Polled
from msbs_graph.parameters import GRAPH_PARAMS, NodeParameters
from msbs_graph.qos import diagnostics_qos, input_qos, publisher_qos
from msbs_graph.readiness import Readiness

# At shutdown, how long a node waits at most for /diagnostics subscribers to acknowledge
# its last report (it returns as soon as they have). Not longer: a reader acknowledges on
# the writer's heartbeat (0.1 s with msbs_graph.middleware's profile, but 3 s under a
# user's profile that keeps Fast DDS's default), and the nodes of a composed process
# close one after the other, so 5 s here took a loaded 4-node process past the runner's
# SIGINT grace. The report is on its way anyway: the runner waits for every final report
# itself (run_graph, FINAL_REPORTS_TIMEOUT_S).
FINAL_REPORT_WAIT_S = 1.0
# ... and for the readers of its outlets (a recorder) to acknowledge all it sent: what a
# reliable reader has acknowledged stays in its queue after the writer is gone.
FINAL_ACK_WAIT_S = 3.0

# A state that changes more often than this is logged once per window.
NOTE_BURST = 4
NOTE_WINDOW_S = 1.0

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR


class LoopNode(Node):
    """Base of the msbs loop nodes: parameters from `TABLE`, counted outlets, diagnostics.

    Subclasses set TABLE (a ParamTable including GRAPH_PARAMS), FIXED (names that cannot
    change after start-up), and implement `check_params`, `apply_params` and `report`.
    """

    TABLE: ParamTable
    FIXED: tuple[str, ...] = ()
    DIAGNOSTICS_PERIOD = 1.0
    # Set by spin_nodes while it builds and runs its nodes: the Tickers of its loop.
    process_tickers: list[Ticker] | None = None
    refused = False  # some node of this process called refuse()

    def __init__(self, node_name: str, **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)  # type: ignore[arg-type]
        fixed = set(self.FIXED) | set(GRAPH_PARAMS.names())
        self.params = NodeParameters(self, self.TABLE, fixed, self.check_params, self.apply_params)
        self.values = self.params.values
        self.lockstep = bool(self.values["lockstep"])
        # Lockstep time is the plant's step: each node stamps what it publishes (and its
        # diagnostics) with the header stamp of the step it handles, `stamp`, rather than
        # subscribing to /clock, which would cost every node a dispatch per step
        # (lockstep across processes 0.66x -> 0.79x real time). use_sim_time:=true works.
        self.stamp = (0, 0)
        self.outlets: list[Outlet] = []
        self.inputs: list[tuple[str, Callable[[], int]]] = []  # topic, matched writers
        self.malformed = 0  # messages on any input that did not unpack (dropped)
        self._final = False  # the report being made is the last (close)
        self._states: dict[str, object] = {}
        self._flaps: dict[str, tuple[float, int, int, str, bytes]] = {}
        self._passive: Node | None = None
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.scheduling = "other"  # set by spin_nodes once the process is configured
        self.cpu_latency = "system"  # the cpu_dma_latency this process holds, if any
        self.tickers: list[Ticker] | None = LoopNode.process_tickers  # spin_nodes' list
        # Set by `refuse`: spin_nodes then ends the process with exit code 2.
        self.refusal: str | None = None
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, diagnostics_qos())
        self._diag_msg = DiagnosticArray()
        self._diag_status = DiagnosticStatus(
            name=self.get_fully_qualified_name().lstrip("/"), hardware_id="msbs"
        )
        self._diag_msg.status = [self._diag_status]
        self._diag_timer = self.create_timer(
            self.DIAGNOSTICS_PERIOD, self._diagnose, clock=self.steady
        )
        self.readiness = Readiness(self, self.readiness_counts)

    # Subclass hooks.
    def check_params(self, new: dict[str, Value], changed: set[str]) -> str | None:
        """Why the would-be values `new` (with `changed` names) are refused, or None."""
        return None

    def apply_params(self, changed: set[str]) -> None:
        """Apply the accepted changes of `changed` (called between two cycles)."""
        raise NotImplementedError

    def report(self) -> tuple[bytes, str, dict[str, object]]:
        """(level, message, key values) for the diagnostics of this window."""
        raise NotImplementedError

    # Shared pieces.
    def refuse(self, reason: str) -> None:
        """Refuse to run, after start-up (a peer's report showed this node's start-up
        parameters unsafe): logged, and spin_nodes exits 2 with `reason` as its line."""
        if self.refusal is None:
            self.refusal = reason
            LoopNode.refused = True
            self.get_logger().error(f"refusing to run: {reason}")

    def periodic(self, period_s: float, callback: Callable[[], None]) -> Any:
        """A steady periodic callback with cancel(): a Ticker when spin_nodes runs this
        node (precise deadlines), else a steady-clock ROS timer (a node built into
        someone else's executor, as the tests do)."""
        if self.tickers is None:
            return self.create_timer(period_s, callback, clock=self.steady)
        ticker = Ticker(period_s, callback)
        self.tickers.append(ticker)
        return ticker

    def readiness_counts(self) -> dict[str, int]:
        """Matched endpoints: writers of each input (`in:`), readers of each outlet
        (`out:`), as the plant's start-up check reads them (msbs.topics)."""
        counts = {"in:" + topic: matched() for topic, matched in self.inputs}
        for o in self.outlets:
            counts["out:" + o.topic] = o.matched_readers()  # in-process readers too
        return counts

    def outlet(self, msg_type: type, topic: str) -> Outlet:
        """A counted publisher on `topic` with the publishers' QoS."""
        out = Outlet(self.create_publisher(msg_type, topic, publisher_qos()), topic)
        self.outlets.append(out)
        return out

    def inlet(
        self,
        msg_type: type,
        topic: str,
        callback: Callable[[Any], None],
        qos: QoSProfile | None = None,
    ) -> object:
        """An executed input: `callback` runs for every message, given as its wire record
        (taken serialized and unpacked: see msbs_graph.wire); a malformed one is counted
        and logged, never passed on. `qos`: the control path's (input_qos) unless given."""
        unpack = wire.codec(msg_type).unpack

        def on_raw(raw: bytes) -> None:
            try:
                rec = unpack(raw)
            except wire.WireError as exc:
                self._malformed(topic, exc)
                return
            callback(rec)

        qos = qos if qos is not None else input_qos(self.lockstep)
        sub = self.create_subscription(msg_type, topic, on_raw, qos, raw=True)
        self.inputs.append((topic, sub.get_publisher_count))
        return sub

    def sequenced(
        self, inputs: Mapping[str, tuple[type, str, int]], out: Outlet, lead: int = 1
    ) -> lockstep.Sequencer:
        """Lockstep inputs through a Sequencer (msbs.loop.lockstep): `inputs` maps each
        channel to (message type, topic, lag). Each step is handed to `lockstep_step(k,
        inputs)` once all its inputs are here, in order; it publishes the step's output
        and returns it packed, for the cache. A repeated input sends the cached output of
        its step again on `out`; a late joiner going back calls `lockstep_restart(k)`."""
        seq = lockstep.Sequencer({c: lag for c, (_t, _topic, lag) in inputs.items()}, lead=lead)

        def run(channel: str, msg: Any) -> None:
            # PlantState names its index `step`; every other loop message `sample_index`.
            index = msg.step if channel == "state" else msg.sample_index
            for kind, k, got in seq.offer(channel, index, msg):
                if kind == lockstep.COMPUTE:
                    seq.store(k, self.lockstep_step(k, got))  # type: ignore[arg-type]
                elif kind == lockstep.REPUBLISH:
                    out.publish(seq.output(k))
                else:
                    self.lockstep_restart(k)

        for channel, (msg_type, topic, _lag) in inputs.items():
            self.inlet(msg_type, topic, functools.partial(run, channel))
        return seq

    def lockstep_step(self, k: int, inputs: dict[str, Any]) -> bytes:
        """Compute and publish lockstep step k from its inputs; return what was sent."""
        raise NotImplementedError

    def lockstep_restart(self, k: int) -> None:
        """A late joiner goes back to step k: start the node's state afresh there."""
        raise NotImplementedError

    def polled(self, msg_type: type, topic: str, qos: QoSProfile | None = None) -> Polled:
        """An input read with take() when the node needs it, never executed."""
        if self._passive is None:
            # A hidden node that no executor spins: its readers fill, nothing dispatches.
            self._passive = Node(
                f"_{self.get_name()}_inputs",
                context=self.context,
                namespace=self.get_namespace(),
                enable_rosout=False,
                start_parameter_services=False,
            )
        polled = Polled(
            self._passive,
            msg_type,
            topic,
            qos if qos is not None else input_qos(self.lockstep),
            self._malformed,
        )
        self.inputs.append((topic, polled.get_publisher_count))
        return polled

    def _malformed(self, topic: str, exc: Exception) -> None:
        self.malformed += 1
        self.note("malformed", str(exc), f"dropped a malformed message on {topic}: {exc}", WARN)

    def destroy_node(self) -> None:
        """Destroy the node and its hidden input node."""
        if self._passive is not None:
            self._passive.destroy_node()
            self._passive = None
        super().destroy_node()

    def note(self, key: str, value: object, text: str, level: bytes = OK) -> bool:
        """Log `text` once when the state `key` changes to `value` (never per cycle).

        A state that flaps (more than NOTE_BURST changes within NOTE_WINDOW_S) is not
        logged for the rest of the window; the diagnostics timer then logs where it ended
        and how many changes were left out."""
        if self._states.get(key, None) == value:
            return False
        self._states[key] = value
        now = time.monotonic()
        start, n, hidden, _t, _l = self._flaps.get(key, (now, 0, 0, "", OK))
        if now - start > NOTE_WINDOW_S:
            start, n = now, 0
        n += 1
        if n > NOTE_BURST:
            self._flaps[key] = (start, n, hidden + 1, text, level)
            return True
        self._flaps[key] = (start, n, 0, text, level)
        self._log(level, text + (f" ({hidden} changes of {key} not logged)" if hidden else ""))
        return True

    def _flush_notes(self) -> None:
        now = time.monotonic()
        for key, (start, _n, hidden, text, level) in list(self._flaps.items()):
            if hidden and now - start > NOTE_WINDOW_S:
                self._flaps[key] = (now, 0, 0, text, level)
                self._log(level, f"{text} ({hidden} changes of {key} not logged)")

    def _log(self, level: bytes, text: str) -> None:
        log = self.get_logger()
        # rclpy ties a severity to each call site: one call per severity.
        if level == ERROR:
            log.error(text)
        elif level == WARN:
            log.warning(text)
        else:
            log.info(text)

    def sent_text(self) -> str:
        """What each outlet sent, as `topic=count` words."""
        return " ".join(f"{o.topic}={o.sent}" for o in self.outlets)

    def _diagnose(self) -> None:
        self._flush_notes()
        level, message, fields = self.report()
        st = self._diag_status
        st.level = level
        st.message = message
        values = [KeyValue(key=k, value=_text(v)) for k, v in fields.items()]
        values.append(KeyValue(key="scheduling", value=self.scheduling))
        values.append(KeyValue(key="cpu_dma_latency", value=self.cpu_latency))
        values.append(KeyValue(key="malformed_messages", value=str(self.malformed)))
        values += [KeyValue(key="sent:" + o.topic, value=str(o.sent)) for o in self.outlets]
        if self._final:  # what a runner waits for: the counts of the whole run
            values.append(KeyValue(key="final_report", value="true"))
        st.values = values
        stamp = self._diag_msg.header.stamp
        if self.lockstep and not self.get_parameter("use_sim_time").value:
            stamp.sec, stamp.nanosec = self.stamp
        else:
            stamp.sec, stamp.nanosec = self.get_clock().now().seconds_nanoseconds()
        self._diag_pub.publish(self._diag_msg)

    def close(self) -> None:
        """Final report (a last /diagnostics message and one log line) with what each
        publisher sent, while the context is still valid."""
        if self.context.ok():
            unacked = [
                o.topic
                for o in self.outlets
                if not o.pub.wait_for_all_acked(  # type: ignore[attr-defined]
                    Duration(seconds=FINAL_ACK_WAIT_S)
                )
            ]
            if unacked:
                self.get_logger().warning(
                    f"readers of {', '.join(unacked)} had not acknowledged everything "
                    f"within {FINAL_ACK_WAIT_S:g} s; a recorder may miss the last messages"
                )
            self._final = True
            self._diagnose()
            # The last report is the one a runner sums up: give a subscriber that is
            # still being discovered a moment, and let every matched one acknowledge it.
            deadline = time.monotonic() + FINAL_REPORT_WAIT_S
            while self._diag_pub.get_subscription_count() == 0 and time.monotonic() < deadline:
                time.sleep(0.01)
            self._diag_pub.wait_for_all_acked(Duration(seconds=FINAL_REPORT_WAIT_S))
        self.get_logger().info(f"shutting down; sent: {self.sent_text()}")


def sequence_fields(seq: lockstep.Sequencer | None) -> dict[str, object]:
    """A lockstep node's sequencing counts for its diagnostics (none in real time).

    `joined_late` > 0 says the node started in the middle of a run (it was restarted):
    the runner reports it, and the run no longer equals `msbs sim`."""
    if seq is None:
        return {}
    c = seq.counts
    return {
        "resent_outputs": c["republished"],
        "duplicate_inputs": c["duplicates"],
        "stale_inputs": c["stale"],
        "dropped_ahead": c["ahead"],
        "joined_late": c["joins_late"],
        "rejoin_resets": c["resets"],
        "joined_at_step": seq.start if seq.joined_late else 0,
    }


def _text(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.6g}" if math.isfinite(v) else str(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)
