"""Counted outlets, executed and polled inputs: the publish and take paths of the loop
nodes. In a composed process with in-process delivery on (msbs_graph.local_bus) the same
objects hand messages between its nodes directly and use DDS for the other processes."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile

from msbs_graph import local_bus, wire

__all__ = ["Outlet", "Polled", "subscribe"]


class Outlet:
    """A publisher that counts what it sent (compared against what a recorder stored).
    `publish` takes a message or its serialized bytes (a wire codec's `pack`).

    Bytes go straight to the rcl publisher (`handle.publish_raw`): rclpy's
    Publisher.publish would first take the handle's destruction guard and test the
    argument's type, 1.1-1.4 us of 1.4-2.6 us per publish here; the loop nodes publish
    from their one executor thread and destroy the publisher only after it stopped.

    With in-process delivery on (msbs_graph.local_bus), the readers of this process get
    the message first, directly; DDS carries it to every other process as before, and
    from the first time its publisher has a matched reader (VOLATILE: a write with none
    reaches nobody, now or later; the composed loop's readers elsewhere read the loop
    trace, so its five writes a period cost 2-6 us each for nothing: docs/model-6dof.md
    Section 17).
    `send(*fields)` packs with the type's wire codec and hands the local readers the
    record of those fields, not an unpacking of the bytes."""

    __slots__ = ("_bus", "_channel", "_make", "_matched", "_pack", "_raw", "pub", "sent", "topic")

    def __init__(self, pub: Publisher, topic: str) -> None:
        self.pub = pub
        self.topic = topic
        self.sent = 0
        self._raw = pub.handle.publish_raw
        self._bus = local_bus.active()
        # rclpy annotates Publisher.msg_type with a bare TypeVar; it is the message class.
        msg_type = cast(type, pub.msg_type)
        self._channel = None if self._bus is None else self._bus.writer(topic, msg_type)
        # The matched readers' count, asked before each write in a composed process until
        # a reader has matched (0.6 us, a write 2-6 us); None: always write (a process of
        # one node has its readers elsewhere; a durable topic keeps what it was sent for
        # readers to come).
        volatile = pub.qos_profile.durability == DurabilityPolicy.VOLATILE
        self._matched = (
            pub.handle.get_subscription_count if self._bus is not None and volatile else None
        )
        # send()'s codec, made at the first send (not every message type has one).
        self._pack: Callable[..., bytes] | None = None
        self._make: Callable[[Any], Any] = tuple

    def publish(self, msg: object, rec: Any = None) -> None:
        """Publish `msg` (a message or its serialized bytes) and count it; `rec`: its wire
        record if the caller has it (the local readers get it instead of an unpacking)."""
        if self._channel is not None:
            # _bus is set whenever _channel is; one test, not two, on the 2 kHz path.
            self._bus.publish(self._channel, msg, rec)  # type: ignore[union-attr]
        matched = self._matched
        if matched is None or matched():
            # Once a reader has matched, every message is written (as in a process of one
            # node): a reader that comes and goes (the other process of `--compose pairs`,
            # `ros2 topic echo`) is never left to the count's timing.
            self._matched = None
            if type(msg) is bytes:
                self._raw(msg)
            else:
                self.pub.publish(msg)
        self.sent += 1

    def send(self, *fields: Any) -> bytes:
        """Publish the message of these flat field values (msbs_graph.wire) and count it;
        its CDR bytes. The local readers get the record of `fields` (the values a reader
        would unpack from the bytes: give Python floats, ints and bools)."""
        pack = self._pack
        if pack is None:
            codec = wire.codec(cast(type, self.pub.msg_type))
            pack, self._pack, self._make = codec.pack, codec.pack, codec.record._make
        raw = pack(*fields)
        ch = self._channel
        self.publish(raw, self._make(fields) if ch is not None and ch.readers else None)
        return raw

    def matched_readers(self) -> int:
        """The readers this outlet reaches: matched over DDS, in-process the local
        readers that have no DDS reader (msbs_graph.local_bus), and those of the loop
        trace if it carries the topic (msbs_graph.trace)."""
        n = self.pub.get_subscription_count()
        if self._channel is not None:
            n += sum(1 for r in self._channel.readers if _without_dds(r))
            if self._channel.tap_index is not None:
                # The recorder and the monitor read the topic in the loop trace's batches.
                n += self._bus.tap.matched()  # type: ignore[union-attr]
        return n


def _without_dds(reader: object) -> bool:
    if isinstance(reader, local_bus.ExecutedReader):
        return reader.sub is None
    # The channel's other readers are polled ones (local_bus), which hold their owner.
    return reader.owner.sub is None  # type: ignore[attr-defined]


def subscribe(
    node: Node,
    msg_type: type,
    topic: str,
    on_raw: Callable[[bytes], None],
    callback: Callable[[Any], None],
    qos: QoSProfile,
) -> Any:
    """An executed input's subscription: rclpy's (`on_raw` gets each message's CDR bytes)
    or, with in-process delivery on, a local reader that calls `callback` with each local
    message's wire record and reads DDS only once a writer elsewhere exists
    (msbs_graph.local_bus). Either has get_publisher_count()."""
    bus = local_bus.active()
    if bus is None:
        return node.create_subscription(msg_type, topic, on_raw, qos, raw=True)
    return bus.executed(node, msg_type, topic, on_raw, callback, qos)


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

    With in-process delivery on (msbs_graph.local_bus), a decoding input takes the
    messages of this process's writers from its local queue first, and has a DDS reader
    (`sub`, None until then) only once a writer elsewhere exists.
    """

    __slots__ = (
        "local",
        "malformed",
        "msg_type",
        "node",
        "on_error",
        "qos",
        "received_ns",
        "received_seq",
        "single",
        "sub",
        "topic",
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
        self.node = node
        self.topic = topic
        self.qos = qos
        self.msg_type = msg_type
        bus = local_bus.active() if decode else None
        self.sub: Any = None
        self.local: local_bus.PolledQueue | None = None
        if bus is None:
            self.open_dds()
        else:
            self.local = bus.polled(self, node, msg_type, qos)
        # KEEP_LAST(1) holds at most the newest message: one take is the whole of latest().
        self.single = qos.history == HistoryPolicy.KEEP_LAST and qos.depth == 1
        self.received_ns = 0  # when DDS received the message last taken (system clock)
        # The DDS publication sequence number (per writer, from 1) of the message last
        # taken; None for an in-process delivery (this process's own writers).
        self.received_seq: int | None = None
        self.unpack = wire.codec(msg_type).unpack if decode else _no_codec
        self.malformed = 0
        self.on_error = on_error

    def open_dds(self) -> None:
        """Make the DDS reader (at once without in-process delivery; with it, once a
        writer elsewhere exists)."""
        if self.sub is None:
            self.sub = self.node.create_subscription(
                self.msg_type, self.topic, _not_executed, self.qos, raw=True
            )

    def take_serialized(self) -> tuple[bytes, int] | None:
        """The oldest message not taken yet from DDS as its CDR bytes, with the time DDS
        received it (ns, system clock), or None; its publication sequence number is kept
        in `received_seq`."""
        if self.sub is None:
            return None
        handle = self.sub.handle
        with handle:
            got = handle.take_message(self.msg_type, True)
        if got is None:
            return None
        self.received_seq = got[1]["publication_sequence_number"]
        return got[0], got[1]["received_timestamp"]

    def take(self) -> Any:
        """The oldest message not taken yet (this process's writers' first), or None."""
        local = self.local
        if local is not None and local.queue:
            rec, self.received_ns = local.queue.popleft()
            self.received_seq = None
            return rec
        while True:
            got = self.take_serialized()
            if got is None:
                return None
            if local is not None and local.channel.is_own(got[0]):
                continue  # delivered in-process already
            try:
                rec = self.unpack(got[0])
            except wire.WireError as exc:
                self.malformed += 1
                if self.on_error is not None:
                    self.on_error(self.topic, exc)
                continue
            self.received_ns = got[1]
            return rec

    def latest(self) -> Any:
        """The newest message not taken yet (older ones are dropped), or None."""
        if self.local is not None:
            return self._latest_of_both()
        if self.single:
            return self.take()
        last = None
        while (m := self.take()) is not None:
            last = m
        return last

    def _latest_of_both(self) -> Any:
        """In-process delivery on: the newest by reception of the local queue and DDS."""
        best, best_ns = None, -1
        while (m := self.take()) is not None:
            if self.received_ns >= best_ns:
                best, best_ns = m, self.received_ns
        if best is not None:
            self.received_ns = best_ns
        return best

    def get_publisher_count(self) -> int:
        """How many writers this input has matched (with in-process delivery on, this
        process's writers, and over DDS once it reads there, which then also matches
        them)."""
        local = self.local
        if local is None:
            # `sub` is rclpy's Subscription here (__init__ made it: open_dds).
            n: int = self.sub.get_publisher_count()
            return n
        own = local.channel.writers
        return own if self.sub is None else max(own, self.sub.get_publisher_count())


def _no_codec(_raw: bytes) -> Any:
    raise TypeError("a Polled made with decode=False has no codec: use take_serialized()")


def _not_executed(_msg: object) -> None:
    raise AssertionError("a polled subscription is taken, not executed")
