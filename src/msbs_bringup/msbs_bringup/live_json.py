"""What the live views (msbs_bringup.live_view_node: the one-axis loop's and the 6-DOF
loop's) share, without rclpy: a loop message as JSON with its JSON schema (the ROS
message's own fields and nesting, a fixed-size array as a JSON array), and the
description of a view (`View`: the topics served, the channels computed from them).

The schema and the conversion are made from the message type's fields
(`get_fields_and_field_types`), walked in the order msbs_graph.wire flattens them (an
array `a` of n as a_0 ... a_n-1), so a wire record (a Polled input's, a loop trace
entry's) becomes the nested message without building a ROS message. Non-finite floats
become null: JSON has no NaN.
"""

from __future__ import annotations

import importlib
import json
import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from msbs.params import ParamError

__all__ = [
    "Derived",
    "JsonMsg",
    "View",
    "dumps",
    "header_schema",
    "json_schema",
    "stamp_ns",
    "to_json",
]

JsonMsg = dict[str, Any]

_INTEGERS = frozenset(
    {"byte", "octet", "char", "uint8", "int8", "uint16", "int16"}
    | {"uint32", "int32", "uint64", "int64"}
)
_FLOATS = frozenset(("float", "double"))


def _primitive(kind: str) -> bool:
    return kind in _INTEGERS or kind in _FLOATS or kind in ("boolean", "string")


def _fields(type_name: str) -> list[tuple[str, Any]]:
    """[(field, primitive name | (primitive name, size) of a fixed-size array | nested
    fields)] of 'pkg/Type', in wire order (msbs_graph.wire flattens an array `a` of n
    into a_0 ... a_n-1, the order `to_json` takes them back in)."""
    pkg, name = type_name.split("/")
    cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
    out: list[tuple[str, Any]] = []
    for field, kind in cls.get_fields_and_field_types().items():
        base, _, size = kind.partition("[")
        if _primitive(kind):
            out.append((field, kind))
        elif size and _primitive(base) and size[:-1].isdigit():
            out.append((field, (base, int(size[:-1]))))
        elif "/" in kind and not size:
            out.append((field, _fields(kind)))
        else:  # a sequence or an array of messages: no loop message has one
            raise ParamError(f"live_view: {type_name}.{field} ({kind}) cannot be served")
    return out


def _type_name(msg_type: type) -> str:
    return f"{msg_type.__module__.split('.')[0]}/{msg_type.__name__}"


def _leaf_schema(kind: str) -> dict[str, Any]:
    if kind == "boolean":
        return {"type": "boolean"}
    if kind == "string":
        return {"type": "string"}
    if kind in _INTEGERS:
        return {"type": "integer"}
    # null: a NaN or infinity (an invalid sample), which JSON cannot carry.
    return {"type": ["number", "null"]}


def _field_schema(kind: Any) -> dict[str, Any]:
    if isinstance(kind, str):
        return _leaf_schema(kind)
    if isinstance(kind, tuple):  # a fixed-size array: a JSON array of that many
        base, n = kind
        return {"type": "array", "items": _leaf_schema(base), "minItems": n, "maxItems": n}
    return _object_schema(kind)


def _object_schema(fields: list[tuple[str, Any]]) -> dict[str, Any]:
    props = {f: _field_schema(k) for f, k in fields}
    return {"type": "object", "properties": props, "required": [f for f, _ in fields]}


def json_schema(msg_type: type) -> dict[str, Any]:
    """The JSON schema of a flat-codec message type (msbs_graph.wire) as the live view
    sends it: the ROS message's own fields and nesting, titled with its ROS type name
    (`msbs_interfaces/msg/PlantState`)."""
    name = _type_name(msg_type)
    pkg, base = name.split("/")
    return {"title": f"{pkg}/msg/{base}", **_object_schema(_fields(name))}


def _clean(v: Any) -> Any:
    if type(v) is float and not math.isfinite(v):
        return None
    return v


def _value(values: Iterator[Any], kind: Any) -> Any:
    if isinstance(kind, str):
        return _clean(next(values))
    if isinstance(kind, tuple):
        return [_clean(next(values)) for _ in range(kind[1])]
    return _nest(values, kind)


def _nest(values: Iterator[Any], fields: list[tuple[str, Any]]) -> dict[str, Any]:
    return {f: _value(values, k) for f, k in fields}


def to_json(msg_type: type) -> Callable[[tuple[Any, ...]], dict[str, Any]]:
    """A function from a wire record of `msg_type` (its flat fields, msbs_graph.wire) to
    the message as a JSON object, nested as the ROS message is; non-finite floats -> None."""
    fields = _fields(_type_name(msg_type))

    def convert(record: tuple[Any, ...]) -> dict[str, Any]:
        return _nest(iter(record), fields)

    return convert


def header_schema() -> dict[str, Any]:
    """The JSON schema of a std_msgs/Header as the live view sends it."""
    return _object_schema(_fields("std_msgs/Header"))


def stamp_ns(obj: JsonMsg) -> int:
    """The header stamp of a JSON message [ns] (lockstep's step 0 is at 0)."""
    st = obj["header"]["stamp"]
    return int(st["sec"]) * 1_000_000_000 + int(st["nanosec"])


def dumps(obj: JsonMsg) -> bytes:
    """`obj` as compact JSON bytes; allow_nan=False: a NaN that slipped past the
    conversion fails here, not in the client."""
    return json.dumps(obj, allow_nan=False, separators=(",", ":")).encode()


@dataclass(frozen=True)
class Derived:
    """A channel a live view computes from the newest messages of served topics:
    `make` gets {topic: its newest JSON message or None} of `inputs` and returns the
    message (with a header) or None (an input missing)."""

    topic: str
    schema: dict[str, Any]
    inputs: frozenset[str]
    make: Callable[[Mapping[str, JsonMsg | None]], JsonMsg | None]


@dataclass(frozen=True)
class View:
    """What a live view serves: the loop's topics (topic, message type), in the order
    of the layout, and the channels computed from them."""

    name: str
    sources: tuple[tuple[str, type], ...]
    derived: tuple[Derived, ...]
