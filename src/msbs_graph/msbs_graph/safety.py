"""The e-stop chain's shared pieces: the safety topic, its QoS, and the publisher check.

On a rig the hardware bridge holds the e-stop latch that reaches the coil (it sends the
rig ESTOP until a re-arm) and publishes it on SAFETY with TRANSIENT_LOCAL durability, so
a controller that (re)starts while the bridge is latched comes up stopped. The rules are
in docs/bridge.md, "E-stop chain". No rclpy beyond the QoS profile.
"""

from __future__ import annotations

from collections.abc import Iterable

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

SAFETY = "/msbs/safety"
# The bridge publishes its latch on every change and again this often [s] while nothing
# changes: TRANSIENT_LOCAL alone gives a node that starts later the current state only if
# that one historical sample reaches it, and once, in a full suite on a loaded machine, a
# restarted controller had not got it after 5 s (the state is published only on change,
# so nothing else would have told it). The repeat bounds that to about a second.
SAFETY_REPEAT_S = 1.0


def safety_qos() -> QoSProfile:
    """RELIABLE, TRANSIENT_LOCAL, last 1: a late subscriber gets the current state."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=1,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


def fqn(namespace: str, name: str) -> str:
    """A node's fully qualified name from its namespace and name."""
    return ("" if namespace == "/" else namespace.rstrip("/")) + "/" + name


def publisher_problem(publishers: Iterable[str], expected: str) -> str:
    """Why the command topic's publishers (fully qualified node names) are not exactly
    one publisher of node `expected`; "" when they are, or when `expected` is "" (off).

    What this can and cannot tell (plain DDS, no DDS Security): node names are what
    each participant says about itself, so it catches a stray `ros2 topic pub`, a test
    node or a second controller, not someone who names a node `controller` on purpose.
    rclpy's MessageInfo carries no publisher GID here, so a message cannot be tied to
    its publisher: the check is on who publishes on the topic, not on each message.
    """
    if not expected:
        return ""
    names = sorted(publishers)
    others = [n for n in names if n != expected]
    if others:
        return f"unexpected publisher(s) on the command topic: {', '.join(others)}"
    if len(names) > 1:
        return f"{len(names)} publishers named {expected} on the command topic"
    return ""
