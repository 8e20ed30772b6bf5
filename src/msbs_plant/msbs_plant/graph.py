"""The rclpy side every msbs node shares: topic names, QoS, parameters declared from the
core tables, diagnostics, executor choice and the process main().

One piece of code per idea, so the plant, sensor, estimator and controller nodes (and the
hardware bridge) cannot drift apart: a node subclasses `LoopNode`, names its ParamTable
and fixed parameters, and gets validated run-time parameter changes, counted publishers,
a 1 Hz /diagnostics report and a clean shutdown.
"""

from __future__ import annotations

import gc
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from msbs_plant import lockstep, realtime, wire
from msbs_plant.readiness import Readiness
from msbs_plant.timing import Ticker
# Topic names live in msbs_plant.topics (no rclpy), re-exported here for the nodes.
from msbs_plant.topics import (CLOCK, COMMAND, CURRENT, DIAGNOSTICS, ESTIMATE,  # noqa: F401
                               POSITION, STATE)
from msbs_plant.params import DEFAULT_PRESET, PRESETS, ParamError, ParamSpec, ParamTable, \
    Value, check_preset, did_you_mean, spec

# Publishers keep enough history that a RELIABLE recorder that stalls for ~2 s at 2 kHz
# (a loaded 2-core machine) still gets every sample; subscribers on the control path
# decide freshness.
PUBLISH_DEPTH = 4000

# Parameters of the graph itself (not of any model), on every loop node.
GRAPH_PARAMS = ParamTable((
    spec("lockstep", "", False, None, None,
         "deterministic mode: the plant advances one period only when the command for the "
         "current step has arrived; the plant publishes /clock (sim time) and every "
         "message and diagnostic is stamped with the sim time of its step"),
    spec("executor", "", "events", None, None,
         "events: rclpy.experimental.EventsExecutor (fast); single: SingleThreadedExecutor",
         ("events", "single")),
    spec("thread_priority", "", 0, 0, 99,
         "0: normal scheduling; 1-99: SCHED_FIFO at this priority for every thread of the "
         "node's process (a real-time rig; needs root or CAP_SYS_NICE, else a warning)"),
    spec("lock_memory", "", False, None, None,
         "mlockall the node's process, so the loop never waits for a page fault"),
    spec("cpu_dma_latency", "us", -1, -1, 1_000_000,
         "-1: leave the CPUs' idle states alone; >= 0: hold /dev/cpu_dma_latency at this "
         "while the process runs (0: CPUs poll instead of sleeping when idle, so a woken "
         "loop thread runs within ~25 us instead of ~130 us on a VM, at the cost of busy "
         "idle CPUs; needs root)"),
))


def publisher_qos() -> QoSProfile:
    """RELIABLE, KEEP_LAST(PUBLISH_DEPTH): a reliable subscriber (recorder) loses nothing, a
    best-effort one (control path) still matches."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=PUBLISH_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def diagnostics_qos() -> QoSProfile:
    """/diagnostics: RELIABLE, TRANSIENT_LOCAL, last 10. A monitor whose discovery of a
    node completes late (processes started together on a loaded machine can take
    seconds) still gets that node's latest reports; volatile subscribers (rqt) match."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def input_qos(lockstep: bool) -> QoSProfile:
    """Control-path subscriptions. Real time: latest value (BEST_EFFORT, depth 1), since a
    late sample is worth nothing and must not queue up behind the fresh one. Lockstep:
    RELIABLE with history, since the handshake must never lose a step."""
    if lockstep:
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=PUBLISH_DEPTH,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


# ---------------------------------------------------------------------------- parameters

def descriptor(s: ParamSpec, read_only: bool = False) -> ParameterDescriptor:
    """A ParameterDescriptor from a core spec: description, unit, range, read-only."""
    unit = f" [{s.unit}]" if s.unit else ""
    d = ParameterDescriptor(
        name=s.name,
        description=f"{s.description}{unit}",
        additional_constraints=("fixed after start-up; " if read_only else "")
        + f"allowed {s.range_text()}",
        read_only=read_only,
    )
    kind = s.kind
    if kind is float and s.lo is not None and s.hi is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(s.lo),
                                                     to_value=float(s.hi), step=0.0)]
    elif kind is int and s.lo is not None and s.hi is not None:
        d.integer_range = [IntegerRange(from_value=int(s.lo), to_value=int(s.hi), step=1)]
    return d


class NodeParameters:
    """Declares `table` on `node` with the defaults of its `preset` parameter, keeps the
    validated values in `values`, and handles run-time changes.

    A change is validated in the on-set callback (each value by its spec, then the whole
    would-be set by `check`, which returns a reason to refuse or None); a refused change
    leaves every value unchanged and ros2 param set prints the reason. Accepted changes are
    applied in the post-set callback through `apply(changed_names)`, between two cycles of
    a single-threaded executor, so they take effect from the next cycle.
    """

    def __init__(self, node: Node, table: ParamTable, fixed: Iterable[str] = (),
                 check: Callable[[dict[str, Value], set[str]], str | None] | None = None,
                 apply: Callable[[set[str]], None] | None = None) -> None:
        self.node = node
        self.table = table
        self.fixed = frozenset(fixed)
        self.check = check
        self.apply = apply
        preset_spec = spec("preset", "", DEFAULT_PRESET, None, None,
                           "parameter preset: picks every other parameter's default", PRESETS)
        preset = str(self._declare(preset_spec, DEFAULT_PRESET, True))
        check_preset(preset)
        self.preset = preset
        self.values: dict[str, Value] = {}
        for s in table:
            self.values[s.name] = self._declare(s, s.default_for(preset), s.name in self.fixed)
        check_overrides(node)
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._applied)

    def _declare(self, s: ParamSpec, default: Value, read_only: bool) -> Value:
        given = _overrides(self.node).get(s.name)
        exact = False
        if (s.kind is float and given is not None
                and given.type_ == Parameter.Type.INTEGER):
            # `k_p: 500` in a params file, `-p k_p:=500`: the number meant, as a double (rcl
            # types it an integer, which a double parameter would refuse).
            default, exact = float(given.value), True
        try:
            p = self.node.declare_parameter(s.name, default, descriptor(s, read_only),
                                            ignore_override=exact)
        except InvalidParameterTypeException:
            raise ParamError(f"{s.name}: wrong type of value, expected {s.kind.__name__} "
                             f"({s.range_text()})") from None
        except (InvalidParameterValueException, ParameterException):
            raise ParamError(f"{s.name}: value is out of range: allowed {s.range_text()}"
                             ) from None
        return s.check(p.value)

    def __getitem__(self, name: str) -> Value:
        return self.values[name]

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        new = dict(self.values)
        changed: set[str] = set()
        for p in params:
            if p.name not in self.table:
                continue
            try:
                new[p.name] = self.table[p.name].check(p.value)
            except ParamError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            if new[p.name] != self.values[p.name]:
                changed.add(p.name)
        if changed and self.check is not None:
            reason = self.check(new, changed)
            if reason:
                self.node.get_logger().warning(
                    f"refused {', '.join(sorted(changed))}: {reason}")
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _applied(self, params: list[Parameter]) -> None:
        changed: set[str] = set()
        for p in params:
            if p.name in self.table:
                value = self.table[p.name].check(p.value)
                if value != self.values[p.name]:
                    self.values[p.name] = value
                    changed.add(p.name)
        if changed:
            text = ", ".join(f"{n}={self.values[n]!r}" for n in sorted(changed))
            self.node.get_logger().info(f"parameters changed: {text}")
            if self.apply is not None:
                self.apply(changed)


def _overrides(node: Node) -> Mapping[str, Parameter]:
    # rclpy keeps a node's -p / --params-file / parameter_overrides values here and has
    # no public accessor for them.
    return getattr(node, "_parameter_overrides", {})


def check_overrides(node: Node) -> None:
    """Refuse, with ParamError naming it and the close declared names, a parameter given
    to `node` (-p, --params-file, parameter_overrides) that neither it nor any other msbs
    node class loaded in this process declares: rclpy would silently ignore it, and
    `-p kp:=5.0` would run with the default k_p. Other loop nodes' names pass, since a
    composed process (loop_container) gives its -p to every node it holds."""
    given = set(_overrides(node))
    unknown = sorted(n for n in given if not node.has_parameter(n)
                     and not n.startswith("qos_overrides."))
    if not unknown:
        return
    known = {"preset"}
    classes = list(LoopNode.__subclasses__())
    while classes:
        cls = classes.pop()
        classes += cls.__subclasses__()
        if (table := getattr(cls, "TABLE", None)) is not None:
            known.update(table.names())
    if unknown := [n for n in unknown if n not in known]:
        declared = [n for n in node.get_parameters_by_prefix("")
                    if not n.startswith("qos_overrides.")]
        raise ParamError("; ".join(
            f"unknown parameter {n!r} for node {node.get_name()}{did_you_mean(n, declared)}"
            for n in unknown))


def ros_value(value: Value) -> str:
    """`value` as a `-p name:=value` literal rcl parses back to the same type."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)  # always has '.' or 'e': parsed as a double, never an integer
    return str(value)


def overrides(values: Mapping[str, Value]) -> list[Parameter]:
    """`parameter_overrides` for building a node in-process from a settings dict."""
    return [Parameter(name, value=value) for name, value in values.items()]


# --------------------------------------------------------------------------- diagnostics

class Outlet:
    """A publisher that counts what it sent (compared against what a recorder stored).
    `publish` takes a message or its serialized bytes (a wire codec's `pack`)."""

    __slots__ = ("pub", "topic", "sent")

    def __init__(self, pub: object, topic: str) -> None:
        self.pub = pub
        self.topic = topic
        self.sent = 0

    def publish(self, msg: object) -> None:
        self.pub.publish(msg)  # type: ignore[attr-defined]
        self.sent += 1


class Polled:
    """A subscription whose messages are taken on demand instead of dispatched.

    At 2 kHz the executor's dispatch of a callback is the main cost of an input; a
    latest-value input (the plant's command at its tick, the controller's estimate and
    the estimator's current when a position arrives) only needs the newest message at
    the moment it is used, so it is taken then, without a callback. Messages are taken
    serialized and unpacked by the wire codec (a record with the message's flat fields);
    a malformed one is counted in `malformed`, passed to `on_error`, and skipped.
    """

    __slots__ = ("sub", "msg_type", "single", "received_ns", "unpack", "malformed",
                 "on_error")

    def __init__(self, node: Node, msg_type: type, topic: str, qos: QoSProfile,
                 on_error: Callable[[str, Exception], None] | None = None) -> None:
        self.sub = node.create_subscription(msg_type, topic, _not_executed, qos, raw=True)
        self.msg_type = msg_type
        # KEEP_LAST(1) holds at most the newest message: one take is the whole of latest().
        self.single = qos.history == HistoryPolicy.KEEP_LAST and qos.depth == 1
        self.received_ns = 0  # when DDS received the message last taken (system clock)
        self.unpack = wire.codec(msg_type).unpack
        self.malformed = 0
        self.on_error = on_error

    def take(self) -> Any:
        """The oldest message not taken yet, or None."""
        handle = self.sub.handle
        while True:
            with handle:
                got = handle.take_message(self.msg_type, True)
            if got is None:
                return None
            try:
                rec = self.unpack(got[0])
            except wire.WireError as exc:
                self.malformed += 1
                if self.on_error is not None:
                    self.on_error(self.sub.topic_name, exc)
                continue
            self.received_ns = got[1]["received_timestamp"]
            return rec

    def latest(self) -> Any:
        """The newest message not taken yet (older ones are dropped), or None."""
        if self.single:
            return self.take()
        last = None
        while (m := self.take()) is not None:
            last = m
        return last

    def get_publisher_count(self) -> int:
        return self.sub.get_publisher_count()


def _not_executed(_msg: object) -> None:
    raise AssertionError("a polled subscription is taken, not executed")


# At shutdown, how long a node waits for /diagnostics subscribers to take its last report.
FINAL_REPORT_WAIT_S = 0.5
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

    def __init__(self, node_name: str, **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)  # type: ignore[arg-type]
        fixed = set(self.FIXED) | set(GRAPH_PARAMS.names())
        self.params = NodeParameters(self, self.TABLE, fixed, self.check_params,
                                     self.apply_params)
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
        self._states: dict[str, object] = {}
        self._flaps: dict[str, tuple[float, int, int, str, bytes]] = {}
        self._passive: Node | None = None
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.scheduling = "other"  # set by spin_nodes once the process is configured
        self.cpu_latency = "system"  # the cpu_dma_latency this process holds, if any
        self.tickers: list[Ticker] | None = None  # spin_nodes' list, when it runs this node
        # Set by `refuse`: spin_nodes then ends the process with exit code 2.
        self.refusal: str | None = None
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, diagnostics_qos())
        self._diag_msg = DiagnosticArray()
        self._diag_status = DiagnosticStatus(name=self.get_fully_qualified_name().lstrip("/"),
                                             hardware_id="msbs")
        self._diag_msg.status = [self._diag_status]
        self._diag_timer = self.create_timer(self.DIAGNOSTICS_PERIOD, self._diagnose,
                                             clock=self.steady)
        self.readiness = Readiness(self, self.readiness_counts)

    # Subclass hooks.
    def check_params(self, new: dict[str, Value], changed: set[str]) -> str | None:
        return None

    def apply_params(self, changed: set[str]) -> None:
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
        (`out:`), as the plant's start-up check reads them (msbs_plant.topics)."""
        counts = {"in:" + topic: matched() for topic, matched in self.inputs}
        for o in self.outlets:
            counts["out:" + o.topic] = o.pub.get_subscription_count()  # type: ignore[attr-defined]
        return counts

    def outlet(self, msg_type: type, topic: str) -> Outlet:
        out = Outlet(self.create_publisher(msg_type, topic, publisher_qos()), topic)
        self.outlets.append(out)
        return out

    def inlet(self, msg_type: type, topic: str, callback: Callable[[Any], None]) -> object:
        """An executed input: `callback` runs for every message, given as its wire record
        (taken serialized and unpacked: see msbs_plant.wire); a malformed one is counted
        and logged, never passed on."""
        unpack = wire.codec(msg_type).unpack

        def on_raw(raw: bytes) -> None:
            try:
                rec = unpack(raw)
            except wire.WireError as exc:
                self._malformed(topic, exc)
                return
            callback(rec)

        sub = self.create_subscription(msg_type, topic, on_raw, input_qos(self.lockstep),
                                       raw=True)
        self.inputs.append((topic, sub.get_publisher_count))
        return sub

    def sequenced(self, inputs: Mapping[str, tuple[type, str, int]], out: Outlet,
                  lead: int = 1) -> lockstep.Sequencer:
        """Lockstep inputs through a Sequencer (msbs_plant.lockstep): `inputs` maps each
        channel to (message type, topic, lag). Each step is handed to `lockstep_step(k,
        inputs)` once all its inputs are here, in order; it publishes the step's output
        and returns it packed, for the cache. A repeated input sends the cached output of
        its step again on `out`; a late joiner going back calls `lockstep_restart(k)`."""
        seq = lockstep.Sequencer({c: lag for c, (_t, _topic, lag) in inputs.items()},
                                 lead=lead)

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
            self.inlet(msg_type, topic, lambda m, c=channel: run(c, m))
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
            self._passive = Node(f"_{self.get_name()}_inputs", context=self.context,
                                 namespace=self.get_namespace(), enable_rosout=False,
                                 start_parameter_services=False)
        polled = Polled(self._passive, msg_type, topic,
                        qos if qos is not None else input_qos(self.lockstep), self._malformed)
        self.inputs.append((topic, polled.get_publisher_count))
        return polled

    def _malformed(self, topic: str, exc: Exception) -> None:
        self.malformed += 1
        self.note("malformed", str(exc), f"dropped a malformed message on {topic}: {exc}",
                  WARN)

    def destroy_node(self) -> None:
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
            unacked = [o.topic for o in self.outlets
                       if not o.pub.wait_for_all_acked(  # type: ignore[attr-defined]
                           Duration(seconds=FINAL_ACK_WAIT_S))]
            if unacked:
                self.get_logger().warning(
                    f"readers of {', '.join(unacked)} had not acknowledged everything "
                    f"within {FINAL_ACK_WAIT_S:g} s; a recorder may miss the last messages")
            self._diagnose()
            # The last report is the one a runner sums up: give a subscriber that is
            # still being discovered a moment, and let every matched one acknowledge it.
            deadline = time.monotonic() + FINAL_REPORT_WAIT_S
            while self._diag_pub.get_subscription_count() == 0 \
                    and time.monotonic() < deadline:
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
    return {"resent_outputs": c["republished"], "duplicate_inputs": c["duplicates"],
            "stale_inputs": c["stale"], "dropped_ahead": c["ahead"],
            "joined_late": c["joins_late"], "rejoin_resets": c["resets"],
            "joined_at_step": seq.start if seq.joined_late else 0}


def _text(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.6g}" if math.isfinite(v) else str(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


# ------------------------------------------------------------------------------ process

def make_executor(kind: str, context: object, log: Callable[[str], None] | None = None
                  ) -> object:
    """EventsExecutor where it works (~16x the throughput here), else SingleThreaded.

    rclpy 7.1's EventsExecutor ignores callback groups and cannot run async callbacks; the
    msbs nodes use neither, so it serves them; `executor: single` is the fallback and the
    benchmark baseline, and an EventsExecutor that fails to build falls back with a note.
    """
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor
            return EventsExecutor(context=context)
        except Exception as exc:  # noqa: BLE001 - any failure means: use the fallback
            if log is not None:
                log(f"EventsExecutor unavailable ({exc}); using SingleThreadedExecutor")
    return SingleThreadedExecutor(context=context)


def configure_process(nodes: list[LoopNode]) -> None:
    """Scheduling, memory locking and CPU idle latency for the process, from its nodes'
    `thread_priority` (the highest), `lock_memory` (any) and `cpu_dma_latency` (the
    lowest set); a refusal is a warning, not a failure, so the same command runs on a
    laptop and on the rig."""
    log = nodes[0].get_logger()
    priority = max(int(n.values["thread_priority"]) for n in nodes)  # type: ignore[call-overload]
    if any(bool(n.values["lock_memory"]) for n in nodes):
        why = realtime.lock_memory()
        if why:
            log.warning(why)
    asked = [int(n.values["cpu_dma_latency"]) for n in nodes]  # type: ignore[call-overload]
    latency = min((us for us in asked if us >= 0), default=-1)
    held = "system"
    if latency >= 0:
        why = realtime.hold_cpu_latency(latency)
        if why:
            log.warning(why)
        else:
            held = f"{latency} us"
    if priority:
        # Every thread at one priority: between processes the middleware's listener
        # threads are on the loop's path too (a hop waits for them), and below the other
        # processes' executor threads they lost 10-25 points of commands in time.
        why = realtime.set_fifo_priority(priority)
        if why:
            log.warning(f"{why}: running with normal scheduling")
    policy, prio = realtime.scheduling()
    text = f"{policy} {prio}" if prio else policy
    for n in nodes:
        n.scheduling = text
        n.cpu_latency = held


def main_for(node_class: type[LoopNode], args: list[str] | None = None) -> int:
    """Run one node in its own process (see spin_nodes)."""
    return spin_nodes((node_class,), args)


def spin_nodes(node_classes: Iterable[type[LoopNode]], args: list[str] | None = None
               ) -> int:
    """Run nodes on one executor in this process until Ctrl-C/SIGTERM; exit 0 without a
    traceback, 2 with a one-line message when their parameters are refused at start-up
    (in a constructor, or later through LoopNode.refuse when a peer's report completes
    the whole-loop check).

    Several nodes in one process (a composed graph) exchange messages inside one DDS
    participant, without a process hop; each still has its own name, parameters,
    services and diagnostics. The signals only set a flag, so the nodes can still log
    their final counts while the context is valid (rclpy's own handlers would shut the
    context down first). The loop spins with spin_once: EventsExecutor.spin() of rclpy
    7.1 never returns here and runs no timers, while spin_once serves the same events at
    the same rate.
    """
    rclpy.init(args=args if args is not None else sys.argv,
               signal_handler_options=SignalHandlerOptions.NO)
    stop: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        stop.append(signum)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    nodes: list[LoopNode] = []
    executor = None
    code = 0
    try:
        for cls in node_classes:
            nodes.append(cls())  # type: ignore[call-arg]
        kinds = {str(n.values["executor"]) for n in nodes}
        executor = make_executor("events" if kinds == {"events"} else "single",
                                 nodes[0].context, nodes[0].get_logger().warning)
        tickers: list[Ticker] = []
        for n in nodes:
            n.tickers = tickers
            executor.add_node(n)  # type: ignore[attr-defined]
        configure_process(nodes)
        # Everything built so far lives as long as the process: out of the collector's
        # sight, a full collection no longer walks rclpy, numpy and the nodes (ms-long
        # pauses in a 500 us loop). The loop itself allocates no reference cycles.
        gc.freeze()
        for n in nodes:
            # One line when the node is up (its signal handlers too): what a supervisor or
            # test waits for before it signals the process.
            n.get_logger().info(f"started ({'lockstep' if n.lockstep else 'real time'}, "
                                f"{type(executor).__name__}, scheduling {n.scheduling})")
        context = nodes[0].context
        spin_once = executor.spin_once  # type: ignore[attr-defined]
        while not stop and context.ok():
            timeout = 0.1
            if tickers:
                now = time.monotonic_ns()
                for t in tickers:
                    if t.active:
                        timeout = min(timeout, max(t.run_due(now), 0) * 1e-9)
                if not all(t.active for t in tickers):
                    tickers[:] = [t for t in tickers if t.active]
            spin_once(timeout_sec=timeout)
            refused = next((n for n in nodes if n.refusal), None)
            if refused is not None:
                print(f"{os.path.basename(sys.argv[0])}: {refused.get_name()}: "
                      f"{refused.refusal}", file=sys.stderr)
                code = 2
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ParamError as exc:
        print(f"{os.path.basename(sys.argv[0])}: {exc}", file=sys.stderr)
        code = 2
    finally:
        for n in nodes:
            n.close()
        if executor is not None:
            executor.shutdown()  # type: ignore[attr-defined]
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()
    return code
