"""The message types and helpers of the msbs_graph.wire tests (test_wire*.py).

Every msbs_interfaces message (discovered from src/msbs_interfaces/msg/*.msg, so a new one
is covered without editing a test) and a set of standard messages made of primitives,
strings and nested types; their layout walked independently of wire.py, an independent
reference CDR writer, value strategies and the round-trip check against
rclpy.serialization.
"""

from __future__ import annotations

import functools
import importlib
import math
import random
import struct
from typing import Any

import rclpy  # noqa: F401 - a missing rclpy fails, never skips
from conftest import WORKSPACE
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message

from msbs_graph.wire import codec

MSG_DIR = WORKSPACE / "src" / "msbs_interfaces" / "msg"
# LoopTrace is no wire-codec message (sequences: msbs_graph.trace packs it, test_trace.py).
MSBS_TYPES = sorted(
    f"msbs_interfaces/{p.stem}" for p in MSG_DIR.glob("*.msg") if p.stem != "LoopTrace"
)

# Standard messages whose fields are all primitives, strings or nested such messages
# (between them every primitive kind the codec maps, two consecutive strings, a string
# last, nested types two deep).
STANDARD_TYPES = [
    "std_msgs/Header",
    "builtin_interfaces/Time",
    "builtin_interfaces/Duration",
    "rosgraph_msgs/Clock",
    "diagnostic_msgs/KeyValue",
    "std_msgs/String",
    "std_msgs/ColorRGBA",
    "std_msgs/Bool",
    "std_msgs/Char",
    "std_msgs/Int8",
    "std_msgs/UInt8",
    "std_msgs/Int16",
    "std_msgs/UInt16",
    "std_msgs/Int32",
    "std_msgs/UInt32",
    "std_msgs/Int64",
    "std_msgs/UInt64",
    "std_msgs/Float32",
    "std_msgs/Float64",
    "geometry_msgs/PoseStamped",
    "geometry_msgs/Vector3Stamped",
]
ALL_TYPES = MSBS_TYPES + STANDARD_TYPES

_INT_RANGES = {
    "int8": (-(2**7), 2**7 - 1),
    "uint8": (0, 2**8 - 1),
    "int16": (-(2**15), 2**15 - 1),
    "uint16": (0, 2**16 - 1),
    "int32": (-(2**31), 2**31 - 1),
    "uint32": (0, 2**32 - 1),
    "int64": (-(2**63), 2**63 - 1),
    "uint64": (0, 2**64 - 1),
}
_CODES = {
    "boolean": "?",
    "int8": "b",
    "uint8": "B",
    "int16": "h",
    "uint16": "H",
    "int32": "i",
    "uint32": "I",
    "int64": "q",
    "uint64": "Q",
    "float": "f",
    "double": "d",
}
F32_MAX = struct.unpack("<f", b"\xff\xff\x7f\x7f")[0]
F32_TINY = struct.unpack("<f", b"\x01\x00\x00\x00")[0]

_EXTREMES: dict[str, list[Any]] = {
    **{k: [lo, hi, 0, -1 if lo else 1, hi // 2 + 1] for k, (lo, hi) in _INT_RANGES.items()},
    "boolean": [True, False],
    "double": [
        math.nan,
        math.inf,
        -math.inf,
        -0.0,
        5e-324,
        1.7976931348623157e308,
        -1.7976931348623157e308,
        2.2250738585072014e-308,
        0.1,
    ],
    "float": [math.nan, math.inf, -math.inf, -0.0, F32_TINY, F32_MAX, -F32_MAX, 0.5],
    "string": ["", "a", "é", "€uro", "😀", "frame/ccd", "x" * 20, "ünïcödé ✓ 漢字"],
}


# ------------------------------------------------------------------------------- helpers


@functools.cache
def _type(name: str) -> type:
    pkg, cls = name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), cls)


@functools.cache
def _layout(name: str) -> tuple[tuple[tuple[Any, ...], str], ...]:
    """((attribute path, rclpy kind), ...) of a message, nested types walked (independently
    of wire._flatten), in field order; an element of a fixed-size array has its index as
    the path's last item."""
    out: list[tuple[tuple[Any, ...], str]] = []
    for field, kind in _type(name).get_fields_and_field_types().items():
        if "/" in kind:
            out += [((field, *path), k) for path, k in _layout(kind)]
        elif kind.endswith("]") and "<" not in kind:  # a fixed-size array: each element
            base, n = kind[:-1].split("[")
            out += [((field, j), base) for j in range(int(n))]
        else:
            out.append(((field,), kind))
    return tuple(out)


def _flat_name(path: tuple[Any, ...]) -> str:
    """The spec: the top-level header's fields unprefixed, every other nested field
    prefixed by its parents' names, an array's element suffixed by its index."""
    if path[0] == "header" and len(path) > 1:
        path = path[1:]
    return "_".join(map(str, path))


def _kinds(name: str) -> list[str]:
    return [k for _p, k in _layout(name)]


def _to_msg(name: str, values: tuple[Any, ...]) -> Any:
    msg = _type(name)()
    for (path, _k), v in zip(_layout(name), values, strict=True):
        obj = msg
        for attr in path[:-1]:
            obj = getattr(obj, attr) if isinstance(attr, str) else obj[attr]
        if isinstance(path[-1], int):
            obj[path[-1]] = v  # an element of the array `obj`
        else:
            setattr(obj, path[-1], v)
    return msg


def _part(obj: Any, attr: Any) -> Any:
    # An attribute, or an array's element as a Python value (rclpy's numpy arrays).
    if isinstance(attr, str):
        return getattr(obj, attr)
    v = obj[attr]
    return v.item() if hasattr(v, "item") else v


def _from_msg(name: str, msg: Any) -> tuple[Any, ...]:
    return tuple(functools.reduce(_part, path, msg) for path, _k in _layout(name))


def _same(a: Any, b: Any) -> bool:
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)
    return a == b


def _assert_values(name: str, got: Any, want: tuple[Any, ...]) -> None:
    fields = codec(_type(name)).fields
    assert len(got) == len(want) == len(fields)
    bad = [(f, g, w) for f, g, w in zip(fields, got, want, strict=True) if not _same(g, w)]
    assert not bad, f"{name}: (field, got, want) differ: {bad}"


def _reference_cdr(name: str, values: tuple[Any, ...], order: str = "<") -> tuple[bytes, bytes]:
    """(bytes, padding mask) of an XCDR1 message, written independently of wire.py: each
    primitive aligned to its size from the end of the 4-byte encapsulation, a string as
    uint32 length (NUL included), bytes, NUL. The mask is 1 at every padding byte."""
    out = bytearray(b"\x00\x01\x00\x00" if order == "<" else b"\x00\x00\x00\x00")
    pad = bytearray(4)

    def align(n: int) -> None:
        k = -(len(out) - 4) % n
        out.extend(bytes(k))
        pad.extend(b"\x01" * k)

    for kind, v in zip(_kinds(name), values, strict=True):
        if kind == "string":
            data = v.encode("utf-8") + b"\x00"
            align(4)
            chunk = struct.pack(order + "I", len(data)) + data
        else:
            code = _CODES[kind]
            align(struct.calcsize(code))
            chunk = struct.pack(order + code, v)
        out.extend(chunk)
        pad.extend(bytes(len(chunk)))
    return bytes(out), bytes(pad)


def _float32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _check_round_trip(name: str, values: tuple[Any, ...]) -> None:
    """Both directions against rclpy, the length, and the bytes (reference exactly; rclpy
    outside the padding)."""
    t = _type(name)
    c = codec(t)
    packed = c.pack(*values)
    _assert_values(name, _from_msg(name, deserialize_message(packed, t)), values)
    typed = serialize_message(_to_msg(name, values))
    # rclpy (rmw_fastrtps) never writes fewer than 8 bytes: it fills a shorter message
    # (std_msgs/Bool: 5 bytes) with uninitialised bytes up to 8. Otherwise equal lengths.
    short = len(packed) < 8 and len(typed) == 8
    assert short or len(packed) == len(typed), f"{name}: pack {len(packed)} B, rclpy {len(typed)} B"
    if short:
        typed = typed[: len(packed)]
    rec = c.unpack(typed)
    assert type(rec) is c.record
    _assert_values(name, rec, values)
    _assert_values(name, c.unpack(packed), values)
    ref, mask = _reference_cdr(name, values)
    assert packed == ref, f"{name}: {packed.hex()} != reference {ref.hex()}"
    kinds = _kinds(name)
    nan32 = "float" in kinds and any(isinstance(v, float) and math.isnan(v) for v in values)
    if not nan32:  # a float32 NaN's payload bits may differ between two conversions
        diff = [
            i
            for i, (p, r, m) in enumerate(zip(packed, typed, mask, strict=True))
            if not m and p != r
        ]
        assert not diff, f"{name}: bytes {diff} differ: {packed.hex()} vs {typed.hex()}"


def _value_strategy(kind: str) -> st.SearchStrategy[Any]:
    if kind in _INT_RANGES:
        lo, hi = _INT_RANGES[kind]
        return st.integers(lo, hi)
    if kind == "boolean":
        return st.booleans()
    if kind == "double":
        return st.floats()
    if kind == "float":
        return st.floats(width=32)
    if kind == "string":
        return st.text(
            st.characters(exclude_characters="\x00", exclude_categories=("Cs",)), max_size=20
        )
    raise AssertionError(f"no strategy for field kind {kind}: add one to wire_cases.py")


def _random_values(name: str, rng: random.Random) -> tuple[Any, ...]:
    """Seeded values: an extreme one or a random one per field."""
    out: list[Any] = []
    for kind in _kinds(name):
        if rng.random() < 0.5:
            out.append(rng.choice(_EXTREMES[kind]))
        elif kind in _INT_RANGES:
            out.append(rng.randint(*_INT_RANGES[kind]))
        elif kind == "boolean":
            out.append(rng.random() < 0.5)
        elif kind in ("double", "float"):
            x = rng.uniform(-1e6, 1e6)
            out.append(_float32(x) if kind == "float" else x)
        else:
            out.append("".join(rng.choice("aé€😀/_ ") for _ in range(rng.randint(0, 20))))
    return tuple(out)


def _text_of_bytes(n: int, ascii_only: bool) -> str:
    """A string of exactly n UTF-8 bytes: ASCII, or 4-, 3- and 2-byte characters."""
    if ascii_only:
        return "a" * n
    text = "😀" * (n // 4)
    return text + {0: "", 1: "a", 2: "é", 3: "€"}[n % 4]


def _sample(name: str) -> tuple[Any, ...]:
    """Plain values, every string non-empty."""
    plain = {"string": "frame", "boolean": True, "double": 1.5, "float": 0.25}
    return tuple(plain.get(k, 7) for k in _kinds(name))
