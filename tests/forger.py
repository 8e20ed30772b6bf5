"""A forger of the loop's inputs, for tests/graph/test_realtime_faults.py's forgery cases:
a process of its own on the run's domain (ROS_DOMAIN_ID of its environment), under
SCHED_FIFO where the machine permits it, that answers the CCD's samples with forgeries:

    python tests/forger.py position --count 20 --readers controller,disturbance_estimator
    python tests/forger.py estimate --count 100 --readers _controller_inputs \
        --until-refusal "500 V bound"
    python tests/forger.py estimate6 --count 100 --readers controller \
        --until-refusal "authority on y"

- `position`: on each even sample k of /msbs/ccd/position, sample k+1 at 0.5 m (the gap is
  0.24 m), flagged valid. It lands if it comes before the CCD's own k+1, which the nodes'
  index gates then drop as a duplicate; the even samples stay the CCD's. One that comes
  late is itself the duplicate, dropped, or (after the CCD's k+2 too, under a catch-up
  burst) late: dropped too (msbs.runtime.sample_index, LATE; a forged k+2 first made the
  CCD's k+1 a backward jump before that, taken for a restart: the nodes started afresh).
- `estimate`: on each sample k, a valid-flagged 1e6 N estimate of sample k. The controller
  takes the newest estimate by reception when its sample k+1 comes, and this one lands if
  it comes after the estimator's own of k (delivered in-process at once) and before the
  CCD's k+1; it is then fresh (one sample old).
- `estimate6` (the 6-DOF graph, tests/graph/test_sixdof_realtime.py): on each sample k of
  C1's /msbs/sixdof/pose, a WrenchEstimate of sample k+AHEAD6 of 1e6 N on x and on y,
  flagged valid. The 6-DOF controller takes the first estimate of each sample (its
  Sequencer: a repeat is a duplicate), and the estimator's own of k+AHEAD6 comes only after
  C1's k+AHEAD6, so this one lands when it comes before that (it is then command
  k+AHEAD6+1's). A composed loop's process, busy most of each period, takes a message from
  another process late: forged for sample k+1, 0 of 6789 landed in one run (363 of 1687 and
  733 of 1243 in others); for k+2, 99-723 of 1288-3092 in three.

Both run above the loop, at RT_PRIORITY + 5 (the loop's own if that is refused): the
callback costs ~50 us a sample, and it answers within the half period also when the loop
catches up after a stall.

Why a process of its own at that priority: the test process (normal scheduling) forged
from the clock, and under DEVELOPERS.md's load (two busy loops and another real-time run)
the kernel's RT throttling stopped the loop for ~50 ms at a time while the test process
ran on: its clock then ran ahead of the loop's samples, and 0 of 20 forged positions and
0 of 39-107 forged estimates reached a node (3 attempts each, 2026-12-24). Answering each
sample as it comes, as the loop's own nodes do, needs no clock; under SCHED_FIFO it is
stopped and resumed with the loop. Measured (2026-12-24): quiet, 7 of 20 positions (1 run)
and 62-112 of ~720 estimates (2 runs) landed; under that load 10-12 of 20 and 14-20 of
940-1380 (3 runs each). Below the loop (the runner's support priority, 70) it was starved
under that load: 52-144 estimates in up to 4 s, 1-9 landed, and one attempt of three
failed (on a host stall, and retried).

Its forged positions come back to its own reader of the CCD's topic (DDS delivers a
process's own messages): every forgery carries FORGED in header.frame_id, and it answers
only the CCD's samples.

It forges once every name in --readers reads the topic and its writer has matched every
reader there, and the CCD's sample --from-sample has come; then until it has sent
--count and the controller's report names --until-refusal (if that is given), or until
--within seconds have passed since the first, whichever comes first. It prints one JSON
line, {"forged", "first", "last", "scheduling"} ("forged" may then be short of --count),
with "error" added when it stopped short of forging (exit 1): the readers not matched
or no CCD sample in 120 s, or no new CCD sample for 3 s once they came.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

MATCH_TIMEOUT_S = 120.0
FORGED = "fault_forger"  # header.frame_id of every forgery
STOPPED_S = 3.0  # no new CCD sample this long: the run ended or stalled
AHEAD6 = 10  # estimate6: forged for the sample this far ahead, 5 ms at 2 kHz (docstring)


class Forger:
    """The forging node: a reader of the CCD's samples, a writer of the forged topic, and
    a reader of /diagnostics for the controller's refusal."""

    def __init__(self, context: Any, args: argparse.Namespace) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.node import Node

        from msbs import topics
        from msbs_graph import qos
        from msbs_interfaces.msg import (
            DisturbanceEstimate,
            PoseMeasurement,
            PositionMeasurement,
            WrenchEstimate,
        )

        self.kind = args.kind
        self.count = args.count
        self.from_sample = args.from_sample
        self.readers = tuple(r for r in args.readers.split(",") if r)
        self.until = args.until_refusal
        self.within = args.within
        self.node = Node(
            "fault_forger", context=context, start_parameter_services=False, enable_rosout=False
        )
        # kind -> (the forged type and topic, the sampled type and topic)
        msg_type, topic, sample_type, samples = {
            "position": (
                PositionMeasurement,
                topics.POSITION,
                PositionMeasurement,
                topics.POSITION,
            ),
            "estimate": (
                DisturbanceEstimate,
                topics.ESTIMATE,
                PositionMeasurement,
                topics.POSITION,
            ),
            "estimate6": (
                WrenchEstimate,
                topics.SIXDOF_ESTIMATE,
                PoseMeasurement,
                topics.SIXDOF_POSE,
            ),
        }[self.kind]
        self.msg_type = msg_type
        self.pub = self.node.create_publisher(msg_type, topic, 10)
        self.node.create_subscription(
            sample_type, samples, self._on_sample, qos.input_qos(lockstep=False)
        )
        self.node.create_subscription(
            DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics, qos.diagnostics_qos()
        )
        self.refusal = ""  # the controller's latest last_refusal
        self.matched = False
        self.newest = -1  # the newest CCD sample index seen
        self.sample_at = time.monotonic()
        self.forged = 0
        self.first = self.last = -1
        self.first_at = 0.0
        self.error = ""

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            if status.name.rsplit("/", 1)[-1] == "controller":
                for kv in status.values:
                    if kv.key == "last_refusal":
                        self.refusal = kv.value

    def check_matched(self) -> bool:
        """Every node of --readers reads the topic, and the writer matched every reader."""
        if not self.matched:
            infos = self.node.get_subscriptions_info_by_topic(self.pub.topic_name)
            names = {i.node_name for i in infos}
            self.matched = set(self.readers) <= names and (
                self.pub.get_subscription_count() >= len(infos)
            )
        return self.matched

    def done(self) -> bool:
        """Enough forged (and the refusal named, if asked), or --within used up."""
        if self.forged == 0:
            return False
        if time.monotonic() - self.first_at >= self.within:
            return True
        return self.forged >= self.count and (not self.until or self.until in self.refusal)

    def _on_sample(self, msg: Any) -> None:
        if msg.header.frame_id == FORGED:
            return  # its own, back (module docstring)
        k = msg.sample_index
        if k <= self.newest:
            return
        self.newest, self.sample_at = k, time.monotonic()
        if k < self.from_sample or not self.matched or self.done():
            return
        if self.kind == "position":
            if k % 2:
                return
            forged = self.msg_type(sample_index=k + 1, position=0.5, valid=True)
        elif self.kind == "estimate6":
            forged = self.msg_type(
                sample_index=k + AHEAD6,
                estimator="td",
                estimate=[1e6, 1e6, 0.0, 0.0, 0.0],
                estimated=[True] * 5,
                valid=[True] * 5,
            )
        else:
            forged = self.msg_type(
                sample_index=k, estimator="td", disturbance_estimate=1e6, valid=True
            )
        forged.header.frame_id = FORGED
        forged.header.stamp.sec, forged.header.stamp.nanosec = divmod(time.time_ns(), 10**9)
        self.pub.publish(forged)
        if self.forged == 0:
            self.first, self.first_at = forged.sample_index, time.monotonic()
        self.forged += 1
        self.last = forged.sample_index

    def run(self, executor: Any) -> None:
        """Spin until done, or until a bound ran out (`error` says which)."""
        start = time.monotonic()
        while not self.done():
            executor.spin_once(timeout_sec=0.01)
            now = time.monotonic()
            if not self.check_matched() and now - start > MATCH_TIMEOUT_S:
                infos = self.node.get_subscriptions_info_by_topic(self.pub.topic_name)
                self.error = (
                    f"{', '.join(self.readers)} not matched as readers of "
                    f"{self.pub.topic_name} in {MATCH_TIMEOUT_S:.0f} s: "
                    f"{sorted(i.node_name for i in infos)}"
                )
                return
            if self.newest < 0 and now - start > MATCH_TIMEOUT_S:
                self.error = f"no CCD sample in {MATCH_TIMEOUT_S:.0f} s"
                return
            if self.newest >= 0 and now - self.sample_at > STOPPED_S:
                self.error = (
                    f"{self.forged} of {self.count} forgeries: no new CCD sample for "
                    f"{now - self.sample_at:.1f} s (newest {self.newest})"
                )
                return


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("kind", choices=("position", "estimate", "estimate6"))
    parser.add_argument("--count", type=int, required=True)
    parser.add_argument("--readers", required=True, help="node names, comma-separated")
    parser.add_argument("--from-sample", type=int, default=2000)
    parser.add_argument("--until-refusal", default="")
    parser.add_argument("--within", type=float, default=4.0)
    args = parser.parse_args(argv)

    import rclpy
    from rclpy.context import Context

    from msbs.runtime import realtime
    from msbs_bringup.run_defaults import RT_PRIORITY
    from msbs_graph import middleware
    from msbs_graph.process import make_executor

    # Before rclpy starts the middleware's threads, so they inherit it (as the runner's
    # monitor does); refused, it forges at normal scheduling and says so.
    wanted = (RT_PRIORITY + 5, RT_PRIORITY)
    scheduling = ""
    for priority in wanted:
        why = realtime.set_fifo_priority(priority)
        if why is None:
            scheduling = f"fifo {priority}"
            break
        scheduling = "normal: " + why
    middleware.use_profile()
    context = Context()
    rclpy.init(context=context)
    forger = Forger(context, args)
    executor: Any = make_executor("events", context)
    executor.add_node(forger.node)
    try:
        forger.run(executor)
    finally:
        executor.shutdown()
        forger.node.destroy_node()
        rclpy.shutdown(context=context)
    out: dict[str, object] = {
        "forged": forger.forged,
        "first": forger.first,
        "last": forger.last,
        "scheduling": scheduling,
    }
    if forger.error:
        out["error"] = forger.error
    print(json.dumps(out), flush=True)
    return 1 if forger.error else 0


if __name__ == "__main__":
    sys.exit(main())
