"""The e-stop chain's shared pieces: the safety topic, its QoS, its outlet, and the
publisher check.

The plant side holds the e-stop latch that reaches the coil (msbs.runtime.coil_guard):
plant_sim in simulation, the hardware bridge on a rig (which also sends the rig ESTOP
until a re-arm); sixdof_plant_sim for the 6-DOF graph, on SIXDOF_SAFETY. It publishes the
latch with TRANSIENT_LOCAL durability (SafetyOutlet), so a controller that (re)starts while
the plant is latched comes up stopped: a controller follows it with PlantLatch (the
one-axis and the 6-DOF controller alike). The rules are in docs/bridge.md, "E-stop chain",
and docs/graph.md's fault table.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import Any

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from msbs_graph.notes import ERROR
from msbs_graph.rclpy_typed import qos_profile
from msbs_interfaces.msg import SafetyState

SAFETY = "/msbs/safety"
SIXDOF_SAFETY = "/msbs/sixdof/safety"  # the 6-DOF plant's latch (its graph's namespace)
# The bridge publishes its latch on every change and again this often [s] while nothing
# changes: TRANSIENT_LOCAL alone gives a node that starts later the current state only if
# that one historical sample reaches it, and once, in a full suite on a loaded machine, a
# restarted controller had not got it after 5 s (the state is published only on change,
# so nothing else would have told it). The repeat bounds that to about a second.
SAFETY_REPEAT_S = 1.0


def safety_qos() -> QoSProfile:
    """RELIABLE, TRANSIENT_LOCAL, last 1: a late subscriber gets the current state."""
    return qos_profile(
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
    its publisher: the check is on who publishes on the topic, not on each message
    (the plant side's CoilGuard checks each command's writer identity instead). A writer
    DDS lists under its placeholder name (its node not known yet) is left out: it is
    named at the next check, once discovery has caught up.
    """
    if not expected:
        return ""
    names = sorted(n for n in publishers if not unknown_publisher(n))
    others = [n for n in names if n != expected]
    if others:
        return f"unexpected publisher(s) on the command topic: {', '.join(others)}"
    if len(names) > 1:
        return f"{len(names)} publishers named {expected} on the command topic"
    return ""


# DDS lists a writer whose participant has not yet said its node's name under these
# placeholders (rmw's graph cache): not known yet, so not foreign either.
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"


def unknown_publisher(name: str) -> bool:
    """True for DDS's placeholder name of a writer whose node is not known yet."""
    return UNKNOWN_NODE in name


class SafetyOutlet:
    """The plant side's latch on `topic` (SAFETY; the 6-DOF plant's SIXDOF_SAFETY):
    published at every change and again every SAFETY_REPEAT_S while it stays (plant_sim,
    hardware_bridge and sixdof_plant_sim alike)."""

    def __init__(self, node: Any, frame_id: str = "plant", topic: str = SAFETY) -> None:
        self.pub = node.create_publisher(SafetyState, topic, safety_qos())
        self.frame_id = frame_id
        self._state: tuple[object, ...] | None = None
        self._sent = 0.0  # steady clock of the last message
        self.published = 0

    def update(
        self,
        estopped: bool,
        reason: str,
        stamp: tuple[int, int],
        rearm_pending: bool = False,
        rig_estop: bool = False,
        rig_local_estop: bool = False,
    ) -> bool:
        """Publish the latch if it changed or the repeat is due; True if it was sent."""
        state = (estopped, rearm_pending, rig_estop, rig_local_estop, reason)
        now = time.monotonic()
        if state == self._state and now - self._sent < SAFETY_REPEAT_S:
            return False
        self._state, self._sent = state, now
        msg = SafetyState(
            estopped=estopped,
            rearm_pending=rearm_pending,
            rig_estop=rig_estop,
            rig_local_estop=rig_local_estop,
            reason=reason,
        )
        msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
        msg.header.frame_id = self.frame_id
        self.pub.publish(msg)
        self.published += 1
        return True


# What a controller's ~/rearm answers while the plant holds the latch.
REARM_REFUSED = "re-arm refused: the plant holds the e-stop; re-arm with /plant/rearm"


class PlantLatch:
    """A controller's following of the plant side's latch on `topic` (SAFETY; the 6-DOF
    controller's SIXDOF_SAFETY), TRANSIENT_LOCAL: when the plant latches, `estop()` is
    called (the controller's law gives 0 V) and `estopped` is True; when the plant
    re-arms (/plant/rearm), `rearm()` is called and control resumes. A controller that
    starts while the plant is latched gets the latched state first and comes up
    e-stopped. Meanwhile the controller's own ~/rearm is refused: `rearm_refusal()`.
    Each change is noted once (note key "bridge_estop", the plant's reason in the text).
    `node`: a LoopNode (create_subscription, note)."""

    def __init__(
        self,
        node: Any,
        estop: Callable[[], None],
        rearm: Callable[[], None],
        topic: str = SAFETY,
    ) -> None:
        self.node = node
        self._estop = estop
        self._rearm = rearm
        self.estopped = False  # the plant holds the latch
        self.sub = node.create_subscription(SafetyState, topic, self.on_safety, safety_qos())

    def on_safety(self, msg: Any) -> None:
        """Follow the plant's latch: latch with it, clear with its re-arm."""
        if msg.estopped and not self.estopped:
            self.estopped = True
            self._estop()
            self.node.note(
                "bridge_estop",
                True,
                f"the plant is e-stopped ({msg.reason}): 0 V until /plant/rearm",
                ERROR,
            )
        elif not msg.estopped and self.estopped:
            self.estopped = False
            self._rearm()
            self.node.note("bridge_estop", False, "the plant re-armed: control resumes")

    def rearm_refusal(self) -> str:
        """Why the controller's own ~/rearm is refused now ("" when it is not): the
        plant holds the latch, which only its re-arm clears."""
        return REARM_REFUSED if self.estopped else ""
