"""`recorder` node: records MSBS topics to a rosbag2 bag (msbs_bag).

Subscriptions are `msbs_graph.endpoints.Polled` inputs that keep the serialized bytes
(decode=False), so nothing is deserialized on the way to the bag. They are not run by
the executor one callback per message (rclpy spends ~90 us on each, too slow for 2 kHz
on several topics on this 2-core machine): they live on a hidden node no executor spins,
and a steady 10 ms timer takes every queued message of every subscription in one batch
(~2 us each). The DDS reader queue (depth QUEUE_DEPTH) holds what arrives in between.

From a composed loop process (loop_container) the loop topics come batched in its loop
trace (msbs_graph.trace: every message published on them, with its topic and publish
time, one batch every 20 ms): the recorder reads the trace instead of each loop topic at
2 kHz and writes each message of a batch into the bag under its own topic at its own
time, so the bag holds the same topics and messages as one read topic by topic; a topic
the trace does not carry is read directly. While the trace is in the graph but no batch
has come yet (at most TRACE_WAIT_S), the loop topics wait, and a direct reader that took
nothing yet gives its topic to the trace when a batch names it. A lost batch is counted
and named (its sequence number), with the messages it held per topic, logged as an error
and in the totals; the runner also sees them missing from `taken:`.

Each message is stored at its DDS receive time (from the trace: its publish time;
system clock, ns). With use_sim_time, messages that carry a stamp (every msbs message's header,
/clock's value) are stored at that stamp instead, since the sim clock only
advances in /clock steps and would lump messages together; others at the
sim clock's time when taken: the newest /clock the recorder has taken (each batch
takes /clock first). It reads /clock like every other input, in the batch, and not
through rclpy's TimeSource, whose /clock callback woke the executor for every message
(2000 a second in lockstep) and was 45 % of the recorder's CPU (BENCHMARKS.md).

Stopping (Ctrl-C, SIGTERM, or stop()) first drains what is already queued,
then closes the bag, so it is complete and readable; totals are logged.
"""

from __future__ import annotations

import importlib
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosgraph_msgs.msg import Clock as ClockMsg

import msbs_bag as bag
from msbs.params import ParamTable, spec
from msbs.topics import LOOP_TOPICS, READINESS, SIXDOF_LOOP_TOPICS
from msbs_graph.endpoints import Polled
from msbs_graph.parameters import NodeParameters
from msbs_graph.process import main_for
from msbs_graph.qos import input_qos, publisher_qos
from msbs_graph.readiness import Readiness
from msbs_graph.shutdown import ProcessMember
from msbs_graph.trace import TRACE, TraceReader

# Reader queue per topic: 2.5 s at 2 kHz. Fast DDS caps a reader's samples at
# 5000 by default; a deeper KEEP_LAST queue stops acknowledging past that.
QUEUE_DEPTH = 5000
POLL_PERIOD_S = 0.01
CLOCK_TOPIC = "/clock"
# How long the loop topics wait for the loop trace's first batch once the trace is in
# the graph (it sends one every 20 ms from its start) before they are read directly [s].
TRACE_WAIT_S = 3.0


# The recorder's settings, fixed at start-up (they make the bag and its timers), declared
# through NodeParameters like every node's; `topics`, a list, is declared apart
# (Recorder._declare_topics).
RECORDER_PARAMS = ParamTable(
    (
        spec(
            "output",
            "",
            "",
            None,
            None,
            "bag directory to create (must not exist; its parent must); empty: "
            "bags/<YYYYmmdd-HHMMSS> under the working directory",
        ),
        spec(
            "storage",
            "",
            bag.DEFAULT_STORAGE,
            None,
            None,
            # No choices here: the writer refuses another name itself, naming the ones it
            # has (bag.STORAGES), as it does for every caller.
            "bag storage: mcap (Jazzy's default) or sqlite3",
        ),
        spec(
            "flush_period",
            "s",
            bag.DEFAULT_FLUSH_PERIOD_S,
            0.001,
            3600.0,
            "time between flushes; after a crash (SIGKILL) everything written before the "
            "last flush is readable",
        ),
        spec(
            "discovery_period",
            "s",
            1.0,
            0.01,
            3600.0,
            "time between looks for new topics to record",
        ),
    )
)


def default_output(now: datetime | None = None) -> Path:
    """bags/<YYYYmmdd-HHMMSS> of `now` (default: the local time now)."""
    return Path("bags") / (now or datetime.now()).strftime("%Y%m%d-%H%M%S")


def message_class(msgtype: str) -> Any:
    """Python class of 'pkg/msg/Name' from its generated module."""
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def _bag_qos(profile: QoSProfile) -> Qos:
    """A publisher's offered QoS as stored in the bag metadata (durations: default)."""
    zero = QosTime(0, 0)
    return Qos(
        history=QosHistory(int(profile.history)),
        depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)),
        durability=QosDurability(int(profile.durability)),
        deadline=zero,
        lifespan=zero,
        liveliness=QosLiveliness(int(profile.liveliness)),
        liveliness_lease_duration=zero,
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


class Recorder(ProcessMember):
    """The `recorder` node: polls every recorded topic in 10 ms batches into a BagWriter and
    reports its matches and takes on the readiness topic (the module docstring has the
    details)."""

    TABLE = RECORDER_PARAMS

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("recorder", **node_kwargs)
        self.wanted = self._declare_topics()  # before NodeParameters checks the names given
        self.params = NodeParameters(self, RECORDER_PARAMS, fixed=RECORDER_PARAMS.names())
        values = self.params.values
        output, storage = str(values["output"]), str(values["storage"])
        flush_period = float(values["flush_period"])
        discovery_period = float(values["discovery_period"])
        self.sim_time = bool(self.get_parameter("use_sim_time").value)
        # The sim clock is the newest /clock taken in a batch (module docstring): rclpy's
        # own /clock subscription is switched off. rclpy has no public call for that; the
        # parameter keeps saying use_sim_time, which is what the recorder does.
        self._time_source.ros_time_is_active = False
        self._sim_ns = 0
        self._open_bag(output, storage, flush_period)
        self.failed: bag.BagError | None = None
        self.stop_requested = False
        self._stamped = bag.stamped_types() if self.sim_time else set()
        self._subs: dict[str, tuple[Polled, bool]] = {}  # topic -> (input, stamped)
        # The loop trace, once in the graph; the topics recorded from it (-> stamped) and
        # those it carries that a direct reader had already taken messages of.
        self._trace: TraceReader | None = None
        self._traced: dict[str, bool] = {}
        self._trace_ignored: set[str] = set()
        self._trace_lost = ""  # what the trace lost, as last logged
        self._make_inputs()
        wanted = self.wanted
        self.get_logger().info(
            f"recording to {self.path} ({storage}, flush every {flush_period:g} s, "
            f"{'header stamps (sim time)' if self.sim_time else 'receive time'}); topics: "
            f"{', '.join(wanted) if wanted else 'every /msbs/ topic'}"
        )
        # The loop topics it will record, reported as not matched until they are, so the
        # plant's step 0 waits for this recorder (msbs.topics); the 6-DOF loop's when
        # asked for by name (msbs run --dof 6 --bag).
        self.expected = [t for t in LOOP_TOPICS if not wanted or t in wanted]
        self.expected += [t for t in SIXDOF_LOOP_TOPICS if t in wanted]
        if self.sim_time and (not wanted or CLOCK_TOPIC in wanted):
            self.expected.append(CLOCK_TOPIC)
        self.readiness = Readiness(self, self.readiness_counts)
        self._discover()
        # Steady clock: with use_sim_time a ROS-time timer would stall while /clock does.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._discovery_timer = self.create_timer(discovery_period, self._discover, clock=steady)
        self._flush_timer = self.create_timer(flush_period, self._flush, clock=steady)
        self._poll_timer = self.create_timer(POLL_PERIOD_S, self.poll, clock=steady)

    def _declare_topics(self) -> list[str]:
        """The `topics` parameter (absolute names; empty: every /msbs/ topic). A list of
        names, which a ParamSpec (one number, flag or text) does not hold: declared here,
        the one parameter of the recorder outside RECORDER_PARAMS."""
        self.declare_parameter(
            "topics",
            Parameter.Type.STRING_ARRAY,
            ParameterDescriptor(
                description="Topics to record (absolute names). Unset or empty: every topic "
                "under /msbs/, plus /clock when use_sim_time; re-discovered every "
                "discovery_period s so topics that appear later are recorded too."
            ),
        )
        try:
            wanted = list(self.get_parameter("topics").value)
        except ParameterUninitializedException:
            wanted = []
        if bad := [t for t in wanted if not t.startswith("/")]:
            raise ValueError(f"recorder: topics must be absolute names, got {bad}")
        return wanted

    def _open_bag(self, output: str, storage: str, flush_period: float) -> None:
        """Create and open the bag at `output` (empty: bags/<YYYYmmdd-HHMMSS>); a
        bag.BagError names the path if it cannot be created."""
        if output:
            path = Path(output)
        else:
            path = default_output()
            path.parent.mkdir(exist_ok=True)  # the default's parent is ours to create
        self.writer = bag.BagWriter(path, storage=storage, flush_period=flush_period)
        self.writer.open()  # raises a bag.BagError naming the path if it cannot be created
        self.path = path

    def _make_inputs(self) -> None:
        """The hidden node that holds the inputs (no executor spins it: its readers fill,
        nothing dispatches, as LoopNode.polled), and with sim time and /clock not among the
        recorded topics a reader of it all the same, for the time of unstamped messages
        (never written to the bag)."""
        self._inputs = Node(
            "_recorder_inputs",
            context=self.context,
            namespace=self.get_namespace(),
            enable_rosout=False,
            start_parameter_services=False,
        )
        self._skipped: dict[str, str] = {}
        self._clock_only: Polled | None = None
        if self.sim_time and self.wanted and CLOCK_TOPIC not in self.wanted:
            # The newest value is all it needs: the loop's real-time input QoS.
            self._clock_only = Polled(
                self._inputs, ClockMsg, CLOCK_TOPIC, input_qos(lockstep=False), decode=False
            )

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far, by topic."""
        return dict(self.writer.counts)

    def readiness_counts(self) -> dict[str, int]:
        """`in:` matched writers of each topic it records or expects, `taken:` messages
        written of each (what the runner compares with what each publisher sent)."""
        out = {"in:" + t: 0 for t in self.expected}
        for topic, (sub, _stamped) in self._subs.items():
            out["in:" + topic] = sub.get_publisher_count()
        if self._trace is not None and self._traced:
            writers = self._trace.writers()
            out.update(("in:" + topic, writers) for topic in self._traced)
        if not self.wanted:
            out["in:*"] = 1  # records every /msbs topic (msbs.topics.missing_links)
        counts = self.writer.counts
        for topic in [k[3:] for k in out if k != "in:*"]:
            out["taken:" + topic] = counts.get(topic, 0)
        return out

    def _discover(self) -> None:
        if self.failed is not None or not self.writer.is_open:
            return
        # The readiness reports are the graph's own bookkeeping, not data: recorded only
        # when asked for by name.
        names_types = self.get_topic_names_and_types()
        if self._trace is None and any(t == TRACE for t, _ts in names_types):
            self._trace = TraceReader(self._inputs)
            self.get_logger().info(f"the loop topics come batched on {TRACE}: reading it")
        graph = [
            (t, ts)
            for t, ts in names_types
            if t not in self._subs
            and t not in self._traced
            and t != TRACE  # the loop topics' transport, recorded as the topics themselves
            and (t != READINESS or t in self.wanted)
        ]
        extra = [CLOCK_TOPIC] if self.sim_time else []
        chosen, skipped = bag.recordable_topics(graph, self.wanted, extra=extra)
        for topic, why in skipped.items():
            if self._skipped.get(topic) != why:
                self.get_logger().warning(f"not recording {topic}: {why}")
                self._skipped[topic] = why
        for topic, msgtype in chosen.items():
            if not self._awaits_trace(topic):
                self._subscribe(topic, msgtype)

    def _awaits_trace(self, topic: str) -> bool:
        """Whether `topic` is (or may soon be) recorded from the loop trace, not directly."""
        trace = self._trace
        if trace is None or topic in self._trace_ignored:
            return False
        if topic in trace.carried:
            self._from_trace(topic, trace.carried[topic])
            return True
        waiting = time.monotonic() - trace.since < TRACE_WAIT_S
        loop = topic in LOOP_TOPICS or topic in SIXDOF_LOOP_TOPICS
        return loop and not trace.heard() and waiting

    def _from_trace(self, topic: str, msgtype: str) -> None:
        """Record `topic` from the trace from now on, unless a direct reader of it has
        taken messages already (then it stays direct: switching could skip or repeat)."""
        if topic in self._traced or topic in self._trace_ignored:
            return
        if self.wanted and topic not in self.wanted:
            self._trace_ignored.add(topic)
            return
        direct = self._subs.get(topic)
        if direct is not None:
            if self.writer.counts.get(topic, 0):
                self._trace_ignored.add(topic)
                self.get_logger().info(f"{topic}: read directly already; not from {TRACE}")
                return
            self._inputs.destroy_subscription(direct[0].sub)
            del self._subs[topic]
        offered = [i.qos_profile for i in self.get_publishers_info_by_topic(topic)]
        self.writer.add_topic(topic, msgtype, [_bag_qos(q) for q in offered or [publisher_qos()]])
        self._traced[topic] = msgtype in self._stamped
        self._skipped.pop(topic, None)
        self.get_logger().info(f"recording {topic} [{msgtype}] from {TRACE}")

    def _subscribe(self, topic: str, msgtype: str) -> None:
        offered = [i.qos_profile for i in self.get_publishers_info_by_topic(topic)]
        if not offered:
            return  # publisher gone again: wait for the next discovery
        # A reliable reader does not match a best-effort writer: follow the publishers.
        best_effort = any(q.reliability == ReliabilityPolicy.BEST_EFFORT for q in offered)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=QUEUE_DEPTH,
            reliability=ReliabilityPolicy.BEST_EFFORT
            if best_effort
            else ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )
        try:
            cls = message_class(msgtype)
        except (ImportError, AttributeError, ValueError) as exc:
            self.get_logger().warning(f"not recording {topic}: cannot import {msgtype}: {exc}")
            self._skipped[topic] = "no message class"
            return
        self.writer.add_topic(topic, msgtype, [_bag_qos(q) for q in offered])
        sub = Polled(self._inputs, cls, topic, qos, decode=False)
        self._subs[topic] = (sub, msgtype in self._stamped)
        if topic == CLOCK_TOPIC:  # first in every batch: the sim clock of the others
            self._subs = {topic: self._subs.pop(topic), **self._subs}
        self._skipped.pop(topic, None)
        self.get_logger().info(
            f"recording {topic} [{msgtype}]"
            + (
                " best effort: the publisher offers no more, messages may be lost"
                if best_effort
                else ""
            )
        )

    def poll(self) -> int:
        """Write every message queued on every subscription; returns how many."""
        if self.failed is not None or not self.writer.is_open:
            return 0
        taken = 0
        try:
            if self._clock_only is not None:
                while (got := self._clock_only.take_serialized()) is not None:
                    self._sim_ns = bag.cdr_stamp_ns(got[0])
            if self._trace is not None:
                taken += self._poll_trace(self._trace)
            for topic, (sub, stamped) in self._subs.items():
                while (got := sub.take_serialized()) is not None:
                    raw, received_ns = got
                    if stamped:
                        stamp = bag.cdr_stamp_ns(raw)
                        if topic == CLOCK_TOPIC:
                            self._sim_ns = stamp
                    elif self.sim_time:
                        stamp = self._sim_ns
                    else:
                        stamp = received_ns or time.time_ns()
                    self.writer.write(topic, stamp, raw)
                    taken += 1
        except (bag.BagError, ValueError) as exc:
            self._fail(exc)
        return taken

    def _poll_trace(self, trace: TraceReader) -> int:
        """Write every message of the trace's batches that arrived; how many."""
        taken = 0
        heard = trace.heard()
        traced, write = self._traced, self.writer.write
        for batch in trace.batches():
            for topic, kind in zip(batch.topics, batch.types, strict=True):
                if topic not in traced:
                    self._from_trace(topic, kind)
            names = batch.topics
            for i, stamp_ns, raw in batch.entries:
                topic = names[i]
                stamped = traced.get(topic)
                if stamped is None:
                    continue  # not recorded from the trace
                if stamped:
                    stamp = bag.cdr_stamp_ns(raw)
                elif self.sim_time:
                    stamp = self._sim_ns
                else:
                    stamp = stamp_ns
                write(topic, stamp, raw)
                taken += 1
        if not heard and trace.heard():
            self._discover()  # the loop topics the trace does not carry: read directly now
        lost = trace.lost_text()
        if lost != self._trace_lost:
            self._trace_lost = lost
            self.get_logger().error(f"{TRACE}: {lost}")
        return taken

    def _flush(self) -> None:
        if self.writer.is_open:
            try:
                self.writer.flush()
            except bag.BagError as exc:
                self._fail(exc)

    def _fail(self, exc: Exception) -> None:
        self.failed = exc if isinstance(exc, bag.BagError) else bag.BagWriteError(str(exc))
        self.get_logger().error(f"recording stopped: {exc}")
        self.writer.abort()
        self.stop_requested = True

    def drain(self, idle_sec: float = 0.2, limit_sec: float = 5.0) -> None:
        """Take queued messages until none has arrived for idle_sec and no loop process
        that is closing still owes its trace's final batch (at most limit_sec)."""
        now = time.monotonic()
        end, idle_until = now + limit_sec, now + idle_sec
        trace = self._trace
        while self.writer.is_open and (now := time.monotonic()) < end:
            # A loop process still closing sends its trace's final batch: wait for it.
            closing = trace is not None and trace.writers() > 0 and not trace.finished()
            if now >= idle_until and not closing:
                break
            if self.poll():
                idle_until = time.monotonic() + idle_sec
            else:
                time.sleep(POLL_PERIOD_S)

    def stop(self) -> None:
        """Take what is queued, close the bag (idempotent) and log what it holds."""
        if self.context.ok():
            self.drain()
        for sub, _ in self._subs.values():
            self._inputs.destroy_subscription(sub.sub)
        self._subs.clear()
        if self._trace is not None:
            self._trace.close()
        if self._clock_only is not None:
            self._inputs.destroy_subscription(self._clock_only.sub)
            self._clock_only = None
        for timer in (self._discovery_timer, self._flush_timer, self._poll_timer):
            timer.cancel()
        counts = self.counts
        if self.writer.is_open:
            try:
                self.writer.close()
            except bag.BagError as exc:
                self.failed = exc
                self.get_logger().error(f"closing the bag failed: {exc}")
        total = sum(counts.values())
        totals = ", ".join(f"{t}={n}" for t, n in sorted(counts.items())) or "no topics"
        lost = self._trace.lost_text() if self._trace is not None else ""
        if lost:
            totals += f"; LOST in {TRACE}: {lost}"
        if self.failed is None and not lost:
            self.get_logger().info(f"bag {self.path} complete: {total} messages; {totals}")
        elif self.failed is None:
            self.get_logger().error(f"bag {self.path} INCOMPLETE: {total} messages; {totals}")
        else:
            kept = sum(self.writer.flushed_counts.values())
            self.get_logger().error(
                f"bag {self.path} INCOMPLETE: {total} messages received ({totals}), "
                f"{kept} flushed before the error are readable"
            )

    def close(self) -> None:
        """The process's end (msbs_graph.process): take what is queued, close the bag."""
        self.get_logger().info("stopping: taking the queued messages, closing the bag")
        self.stop()

    def exit_code(self) -> int:
        """1 if recording failed, else 0."""
        return 1 if self.failed is not None else 0

    def destroy_node(self) -> None:
        """Destroy the hidden input node too."""
        self._inputs.destroy_node()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run the recorder until SIGINT/SIGTERM (or a failed bag), then drain its queues and
    close the bag; 0, 1 if recording failed, 2 if its parameters or output were refused.
    A signal only asks to stop (msbs_graph.process), so queued messages are drained and
    the bag is closed before the context goes down."""
    return main_for(Recorder, args, start_errors=(bag.BagError, ValueError))


if __name__ == "__main__":
    sys.exit(main())
