"""Typed doors onto the rclpy calls msbs_graph makes that rclpy leaves unannotated.

msbs_graph is checked with every flag of `mypy --strict` (mypy.ini), which refuses a call
to an unannotated function. rclpy (2.x, Jazzy) ships py.typed but leaves a few of the
calls every node makes untyped: `QoSProfile(**kwargs)`, `Node.get_logger()`,
`Node.destroy_node()` and `Parameter(name, value=...)` with its `to_parameter_msg()`.
Each is made here once, behind a signature that says what goes in and comes out, with the
one `no-untyped-call` ignore it needs; the rest of the layer calls these.
"""

from __future__ import annotations

from typing import Any, Protocol

from rcl_interfaces.msg import Parameter as ParameterMsg
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from msbs.params import Value

__all__ = ["Logger", "destroy", "logger_of", "parameter", "parameter_msg", "qos_profile"]


class Logger(Protocol):
    """What the layer uses of rclpy's RcutilsLogger (its methods are unannotated).
    Keyword arguments are rcutils' (`throttle_duration_sec`, `once`, ...); each returns
    whether the message was logged."""

    def debug(self, message: str, **kwargs: Any) -> bool:
        """Log `message` at DEBUG."""

    def info(self, message: str, **kwargs: Any) -> bool:
        """Log `message` at INFO."""

    def warning(self, message: str, **kwargs: Any) -> bool:
        """Log `message` at WARN."""

    def error(self, message: str, **kwargs: Any) -> bool:
        """Log `message` at ERROR."""

    def fatal(self, message: str, **kwargs: Any) -> bool:
        """Log `message` at FATAL."""


def qos_profile(
    *,
    history: HistoryPolicy,
    depth: int,
    reliability: ReliabilityPolicy,
    durability: DurabilityPolicy,
) -> QoSProfile:
    """A QoSProfile with these four policies (every profile of msbs_graph sets them all)."""
    # rclpy: QoSProfile.__init__(self, **kwargs) is unannotated.
    return QoSProfile(  # type: ignore[no-untyped-call]
        history=history, depth=depth, reliability=reliability, durability=durability
    )


def logger_of(node: Node) -> Logger:
    """`node`'s logger (Node.get_logger)."""
    # rclpy: Node.get_logger(self) is unannotated (it returns an RcutilsLogger).
    logger: Logger = node.get_logger()  # type: ignore[no-untyped-call]
    return logger


def destroy(node: Node) -> None:
    """rclpy's own Node.destroy_node on `node`, not a subclass's override: for a plain
    Node, and as the base call of ProcessMember.destroy_node (a process member is
    destroyed by its own `destroy_node()`, which is typed)."""
    # rclpy: Node.destroy_node(self) is unannotated.
    Node.destroy_node(node)  # type: ignore[no-untyped-call]
    # A lifecycle node's state machine holds its lifecycle services and a reference to the
    # rcl node, and rclpy (Jazzy) destroys it only when the object is freed: until then
    # the node and those services stay in the graph (seen from a fresh participant).
    machine = getattr(node, "_state_machine", None)
    if machine is not None:
        machine.destroy_when_not_in_use()


def parameter(name: str, value: Value) -> Parameter:
    """An rclpy Parameter `name` holding `value` (its type inferred from the value)."""
    # rclpy: Parameter.__init__(self, name, type_=None, value=None) is unannotated.
    return Parameter(name, value=value)  # type: ignore[no-untyped-call]


def parameter_msg(name: str, value: Value) -> ParameterMsg:
    """The rcl_interfaces/Parameter message of `parameter(name, value)`."""
    # rclpy: Parameter.to_parameter_msg(self) is unannotated.
    return parameter(name, value).to_parameter_msg()  # type: ignore[no-untyped-call]
