"""How a node ends in a process: the member contract and the loop nodes' final report.

`ProcessMember` is what the one process main (msbs_graph.process.spin_nodes) asks of
every node it runs, a loop node, the recorder or the live view alike: `close()` while
the context is still valid (the node's last words: a final report, a drained queue, a
closed bag), `stop_requested` (the node ends the process itself, as a recorder whose bag
failed does) and `exit_code()` (what the process exits with on a normal stop).

A process member whose constructor raises (a parameter out of range, a port in use)
destroys what it had made before the error goes on (`_DestroyedIfUnbuilt`): its
publishers, services and rcl node. Else the half-built node stays in the graph, a live
`plant` with its services, until the garbage collector finds it, and every later node
in that process's domain sees it: one test process saw two such `plant`s beside the
next test's plant.

`final_report` is a loop node's close: every reader of its outlets (a recorder) has
acknowledged what it sent, then a last /diagnostics message marked `final_report` (the
counts of the whole run, which the runner sums up) is out and acknowledged, then one log
line with what each outlet sent.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from typing import Any

from rclpy.duration import Duration
from rclpy.node import Node

from msbs_graph.diagnostics import Diagnostics
from msbs_graph.endpoints import Outlet
from msbs_graph.rclpy_typed import destroy, logger_of

__all__ = ["FINAL_ACK_WAIT_S", "FINAL_REPORT_WAIT_S", "ProcessMember", "final_report", "sent_text"]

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


class _DestroyedIfUnbuilt(type):
    """The metaclass of ProcessMember: a node whose constructor raises is destroyed
    (rclpy's Node.destroy_node: its entities and its rcl node) before the error goes on
    (module docstring). type.__call__ written out, so the half-built object is in hand."""

    def __call__(cls, *args: Any, **kwargs: Any) -> Any:
        made: type[Any] = cls  # the class being called (this metaclass's instance)
        node = object.__new__(made)  # no msbs node (nor rclpy's) defines __new__
        try:
            node.__init__(*args, **kwargs)
        except BaseException:
            _destroy_unbuilt(node)
            raise
        return node


def _destroy_unbuilt(node: Node) -> None:
    """Destroy a node whose constructor raised, if rclpy's part of it was made; never
    raises itself (the constructor's error is the one to see)."""
    if getattr(node, "_Node__node", None) is None:  # rclpy's Node.__init__ did not finish
        return
    try:
        destroy(node)
    except Exception as exc:  # the constructor's error goes on, not this one
        print(f"msbs: a node whose constructor failed was not destroyed: {exc!r}", file=sys.stderr)


class ProcessMember(Node, metaclass=_DestroyedIfUnbuilt):
    """A node the process main runs (the module docstring has the contract); the
    defaults: nothing to close, never ends the process itself, exit code 0. If its
    constructor raises, the node is destroyed first (module docstring)."""

    stop_requested = False

    def close(self) -> None:
        """The node's last words, while the context is still valid."""

    def exit_code(self) -> int:
        """The process's exit code on a normal stop, as far as this node is concerned."""
        return 0

    def destroy_node(self) -> None:
        """Destroy the node (rclpy's Node.destroy_node, typed; a subclass that holds more
        extends it and calls this last)."""
        destroy(self)


def sent_text(outlets: Sequence[Outlet]) -> str:
    """What each outlet sent, as `topic=count` words."""
    return " ".join(f"{o.topic}={o.sent}" for o in outlets)


def final_report(node: Node, outlets: Sequence[Outlet], diagnostics: Diagnostics) -> None:
    """Close a loop node (the module docstring): its outlets acknowledged, its final
    report out and acknowledged, a log line of what it sent."""
    if node.context.ok():
        unacked = [
            o.topic
            for o in outlets
            if not o.pub.wait_for_all_acked(Duration(seconds=FINAL_ACK_WAIT_S))
        ]
        if unacked:
            logger_of(node).warning(
                f"readers of {', '.join(unacked)} had not acknowledged everything "
                f"within {FINAL_ACK_WAIT_S:g} s; a recorder may miss the last messages"
            )
        diagnostics.final = True
        diagnostics.publish()
        # The last report is the one a runner sums up: give a subscriber that is still
        # being discovered a moment, and let every matched one acknowledge it.
        pub = diagnostics.pub
        deadline = time.monotonic() + FINAL_REPORT_WAIT_S
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        pub.wait_for_all_acked(Duration(seconds=FINAL_REPORT_WAIT_S))
    logger_of(node).info(f"shutting down; sent: {sent_text(outlets)}")
