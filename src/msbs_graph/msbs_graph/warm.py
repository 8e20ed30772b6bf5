"""The wire codecs of a loop node's messages warmed before its start (msbs.sixdof.warmup
has why: a real-time plant does not wait for a node's cold first samples).

`warm_codecs(*types)` serializes each type's default message, unpacks it with its codec
(msbs_graph.wire, the take path) and packs the record again (the send path) and makes
its record (a local reader's), so their first run is not the first sample's.
"""

from __future__ import annotations

from rclpy.serialization import serialize_message

from msbs_graph import wire

__all__ = ["warm_codecs"]


def warm_codecs(*msg_types: type) -> None:
    """Run each type's codec once on its default message: unpack, pack, record."""
    for msg_type in msg_types:
        codec = wire.codec(msg_type)
        rec = codec.unpack(serialize_message(msg_type()))
        codec.pack(*rec)
        codec.record._make(tuple(rec))
