"""QoS profiles of the msbs graph: publishers, inputs, diagnostics."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from msbs_graph.rclpy_typed import qos_profile

# Publishers keep enough history (10 s at 2 kHz) that a RELIABLE recorder or monitor on a
# loaded machine still gets every sample; subscribers on the control path decide
# freshness. 4000 (2 s) was too short: a 60 s real-time recording next to two busy loops
# and another graph (scripts/with-load, load average ~27 on 2 vCPUs) lost 3639 currents,
# 4298 states and 8975 commands, in runs of up to ~430 steps, although every reader had
# acknowledged everything at shutdown (evicted unacknowledged from the writers' history);
# with 20000 the same run lost none (twice; a rerun at 4000 lost 5107 currents again).
# Cost: ~6 MB per publisher when its history is full.
PUBLISH_DEPTH = 20000
# A reader's queue (lockstep inputs, the balance). Not PUBLISH_DEPTH: Fast DDS caps a
# reader at 5000 samples by default, and a KEEP_LAST reader deeper than that received
# nothing at all here (the recorder's QUEUE_DEPTH says the same).
READER_DEPTH = 4000


def publisher_qos() -> QoSProfile:
    """RELIABLE, KEEP_LAST(PUBLISH_DEPTH): a reliable subscriber (recorder) loses nothing, a
    best-effort one (control path) still matches."""
    return qos_profile(
        history=HistoryPolicy.KEEP_LAST,
        depth=PUBLISH_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


def diagnostics_qos() -> QoSProfile:
    """/diagnostics: RELIABLE, TRANSIENT_LOCAL, last 10. A monitor whose discovery of a
    node completes late (processes started together on a loaded machine can take
    seconds) still gets that node's latest reports; volatile subscribers (rqt) match."""
    return qos_profile(
        history=HistoryPolicy.KEEP_LAST,
        depth=10,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


def input_qos(lockstep: bool) -> QoSProfile:
    """Control-path subscriptions. Real time: latest value (BEST_EFFORT, depth 1), since a
    late sample is worth nothing and must not queue up behind the fresh one. Lockstep:
    RELIABLE with history, since the handshake must never lose a step."""
    if lockstep:
        return qos_profile(
            history=HistoryPolicy.KEEP_LAST,
            depth=READER_DEPTH,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )
    return qos_profile(
        history=HistoryPolicy.KEEP_LAST,
        depth=1,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )
