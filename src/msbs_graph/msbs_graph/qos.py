"""QoS profiles of the msbs graph: publishers, inputs, diagnostics."""

from __future__ import annotations


from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


# Publishers keep enough history that a RELIABLE recorder that stalls for ~2 s at 2 kHz

# (a loaded 2-core machine) still gets every sample; subscribers on the control path
# decide freshness.
PUBLISH_DEPTH = 4000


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
