"""Counted outlets and polled inputs: the publish and take paths of the loop nodes."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile

from msbs_graph import wire


class Outlet:
    """A publisher that counts what it sent (compared against what a recorder stored).
    `publish` takes a message or its serialized bytes (a wire codec's `pack`).

    Bytes go straight to the rcl publisher (`handle.publish_raw`): rclpy's
    Publisher.publish would first take the handle's destruction guard and test the
    argument's type, 1.1-1.4 us of 1.4-2.6 us per publish here; the loop nodes publish
    from their one executor thread and destroy the publisher only after it stopped."""

    __slots__ = ("_raw", "pub", "sent", "topic")

    def __init__(self, pub: object, topic: str) -> None:
        self.pub = pub
        self.topic = topic
        self.sent = 0
        self._raw = pub.handle.publish_raw  # type: ignore[attr-defined]

    def publish(self, msg: object) -> None:
        """Publish `msg` (a message or its serialized bytes) and count it."""
        if type(msg) is bytes:
            self._raw(msg)
        else:
            self.pub.publish(msg)  # type: ignore[attr-defined]
        self.sent += 1


class Polled:
    """A subscription whose messages are taken on demand instead of dispatched.

    At 2 kHz the executor's dispatch of a callback is the main cost of an input; a
    latest-value input (the plant's command at its tick, the controller's estimate and
    the estimator's current when a position arrives) only needs the newest message at
    the moment it is used, so it is taken then, without a callback. Messages are taken
    serialized and unpacked by the wire codec (a record with the message's flat fields);
    a malformed one is counted in `malformed`, passed to `on_error`, and skipped. With
    `decode=False` (a recorder storing the bytes as they came, of any message type) there
    is no codec and only `take_serialized` is used.
    """

    __slots__ = (
        "malformed",
        "msg_type",
        "on_error",
        "received_ns",
        "single",
        "sub",
        "unpack",
    )

    def __init__(
        self,
        node: Node,
        msg_type: type,
        topic: str,
        qos: QoSProfile,
        on_error: Callable[[str, Exception], None] | None = None,
        *,
        decode: bool = True,
    ) -> None:
        self.sub = node.create_subscription(msg_type, topic, _not_executed, qos, raw=True)
        self.msg_type = msg_type
        # KEEP_LAST(1) holds at most the newest message: one take is the whole of latest().
        self.single = qos.history == HistoryPolicy.KEEP_LAST and qos.depth == 1
        self.received_ns = 0  # when DDS received the message last taken (system clock)
        self.unpack = wire.codec(msg_type).unpack if decode else _no_codec
        self.malformed = 0
        self.on_error = on_error

    def take_serialized(self) -> tuple[bytes, int] | None:
        """The oldest message not taken yet as its CDR bytes, with the time DDS received
        it (ns, system clock), or None."""
        handle = self.sub.handle
        with handle:
            got = handle.take_message(self.msg_type, True)
        return None if got is None else (got[0], got[1]["received_timestamp"])

    def take(self) -> Any:
        """The oldest message not taken yet, or None."""
        while True:
            got = self.take_serialized()
            if got is None:
                return None
            try:
                rec = self.unpack(got[0])
            except wire.WireError as exc:
                self.malformed += 1
                if self.on_error is not None:
                    self.on_error(self.sub.topic_name, exc)
                continue
            self.received_ns = got[1]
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
        """How many writers this input has matched."""
        return self.sub.get_publisher_count()


def _no_codec(_raw: bytes) -> Any:
    raise TypeError("a Polled made with decode=False has no codec: use take_serialized()")


def _not_executed(_msg: object) -> None:
    raise AssertionError("a polled subscription is taken, not executed")
