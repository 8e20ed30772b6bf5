"""msbs_graph.wire: the CDR codec of the loop messages against rclpy.serialization.

Every msbs_interfaces message (discovered from src/msbs_interfaces/msg/*.msg, so a new one
is covered without editing this file) and a set of standard messages made of primitives,
strings and nested types: the flattened field list, round trips both ways with random
and extreme values (the serialized length equal to rclpy's, the bytes equal to an
independent reference CDR writer and to rclpy's outside the padding, which rclpy may leave
uninitialised), big-endian input, malformed input and misfit values (WireError naming the
type), types without a codec (TypeError), and the codec through a real ROS graph (typed
publisher -> raw Polled input; packed bytes -> typed subscription).
"""

from __future__ import annotations

import functools
import importlib
import itertools
import math
import random
import struct
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import rclpy  # noqa: F401 - a missing rclpy fails, never skips
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message

import msbs_graph as graph
from msbs_graph.wire import Codec, WireError, codec

MSG_DIR = Path(__file__).resolve().parent.parent / "src" / "msbs_interfaces" / "msg"
MSBS_TYPES = sorted(f"msbs_interfaces/{p.stem}" for p in MSG_DIR.glob("*.msg"))

# Standard messages whose fields are all primitives, strings or nested such messages
# (between them every primitive kind the codec maps, two consecutive strings, a string
# last, nested types two deep).
STANDARD_TYPES = [
    "std_msgs/Header", "builtin_interfaces/Time", "builtin_interfaces/Duration",
    "rosgraph_msgs/Clock", "diagnostic_msgs/KeyValue", "std_msgs/String",
    "std_msgs/ColorRGBA", "std_msgs/Bool", "std_msgs/Char", "std_msgs/Int8",
    "std_msgs/UInt8", "std_msgs/Int16", "std_msgs/UInt16", "std_msgs/Int32",
    "std_msgs/UInt32", "std_msgs/Int64", "std_msgs/UInt64", "std_msgs/Float32",
    "std_msgs/Float64", "geometry_msgs/PoseStamped", "geometry_msgs/Vector3Stamped",
]
ALL_TYPES = MSBS_TYPES + STANDARD_TYPES

_INT_RANGES = {
    "int8": (-2**7, 2**7 - 1), "uint8": (0, 2**8 - 1),
    "int16": (-2**15, 2**15 - 1), "uint16": (0, 2**16 - 1),
    "int32": (-2**31, 2**31 - 1), "uint32": (0, 2**32 - 1),
    "int64": (-2**63, 2**63 - 1), "uint64": (0, 2**64 - 1),
}
_CODES = {"boolean": "?", "int8": "b", "uint8": "B", "int16": "h", "uint16": "H",
          "int32": "i", "uint32": "I", "int64": "q", "uint64": "Q", "float": "f",
          "double": "d"}
F32_MAX = struct.unpack("<f", b"\xff\xff\x7f\x7f")[0]
F32_TINY = struct.unpack("<f", b"\x01\x00\x00\x00")[0]

_EXTREMES: dict[str, list[Any]] = {
    **{k: [lo, hi, 0, -1 if lo else 1, hi // 2 + 1] for k, (lo, hi) in _INT_RANGES.items()},
    "boolean": [True, False],
    "double": [math.nan, math.inf, -math.inf, -0.0, 5e-324, 1.7976931348623157e308,
               -1.7976931348623157e308, 2.2250738585072014e-308, 0.1],
    "float": [math.nan, math.inf, -math.inf, -0.0, F32_TINY, F32_MAX, -F32_MAX, 0.5],
    "string": ["", "a", "é", "€uro", "😀", "frame/ccd", "x" * 20, "ünïcödé ✓ 漢字"],
}


# ------------------------------------------------------------------------------- helpers

@functools.cache
def _type(name: str) -> type:
    pkg, cls = name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), cls)


@functools.cache
def _layout(name: str) -> tuple[tuple[tuple[str, ...], str], ...]:
    """((attribute path, rclpy kind), ...) of a message, nested types walked (independently
    of wire._flatten), in field order."""
    out: list[tuple[tuple[str, ...], str]] = []
    for field, kind in _type(name).get_fields_and_field_types().items():
        if "/" in kind:
            out += [((field, *path), k) for path, k in _layout(kind)]
        else:
            out.append(((field,), kind))
    return tuple(out)


def _flat_name(path: tuple[str, ...]) -> str:
    """The spec: the top-level header's fields unprefixed, every other nested field
    prefixed by its parents' names."""
    if path[0] == "header" and len(path) > 1:
        path = path[1:]
    return "_".join(path)


def _kinds(name: str) -> list[str]:
    return [k for _p, k in _layout(name)]


def _to_msg(name: str, values: tuple[Any, ...]) -> Any:
    msg = _type(name)()
    for (path, _k), v in zip(_layout(name), values, strict=True):
        obj = msg
        for attr in path[:-1]:
            obj = getattr(obj, attr)
        setattr(obj, path[-1], v)
    return msg


def _from_msg(name: str, msg: Any) -> tuple[Any, ...]:
    return tuple(functools.reduce(getattr, path, msg) for path, _k in _layout(name))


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


def _reference_cdr(name: str, values: tuple[Any, ...], order: str = "<"
                   ) -> tuple[bytes, bytes]:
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
    assert short or len(packed) == len(typed), \
        f"{name}: pack {len(packed)} B, rclpy {len(typed)} B"
    if short:
        typed = typed[:len(packed)]
    rec = c.unpack(typed)
    assert type(rec) is c.record
    _assert_values(name, rec, values)
    _assert_values(name, c.unpack(packed), values)
    ref, mask = _reference_cdr(name, values)
    assert packed == ref, f"{name}: {packed.hex()} != reference {ref.hex()}"
    kinds = _kinds(name)
    nan32 = "float" in kinds and any(isinstance(v, float) and math.isnan(v) for v in values)
    if not nan32:  # a float32 NaN's payload bits may differ between two conversions
        diff = [i for i, (p, r, m) in enumerate(zip(packed, typed, mask, strict=True))
                if not m and p != r]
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
        return st.text(st.characters(exclude_characters="\x00", exclude_categories=("Cs",)),
                       max_size=20)
    raise AssertionError(f"no strategy for field kind {kind}: add one to test_wire.py")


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


# ------------------------------------------------------------------------------- fields

def _msg_file_fields(path: Path) -> list[str]:
    """Flat field names from the .msg text itself (comments and constants skipped)."""
    names: list[str] = []
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        kind, rest = line.split(None, 1)
        if "=" in rest.split()[0]:
            continue  # a constant
        field = rest.split()[0]
        if kind in ("std_msgs/Header", "Header") and field == "header":
            names += ["stamp_sec", "stamp_nanosec", "frame_id"]
        elif "/" in kind:
            names += [_flat_name((field, *p)) for p, _k in _layout(kind)]
        else:
            names.append(field)
    return names


def test_every_msg_file_is_covered() -> None:
    assert len(MSBS_TYPES) >= 5
    assert {"msbs_interfaces/CoilCommand", "msbs_interfaces/CoilCurrent",
            "msbs_interfaces/DisturbanceEstimate", "msbs_interfaces/PlantState",
            "msbs_interfaces/PositionMeasurement"} <= set(MSBS_TYPES)


@pytest.mark.parametrize("name", MSBS_TYPES)
def test_fields_follow_the_msg_file(name: str) -> None:
    c = codec(_type(name))
    expected = _msg_file_fields(MSG_DIR / f"{name.split('/')[1]}.msg")
    assert c.fields[:3] == ("stamp_sec", "stamp_nanosec", "frame_id")
    assert list(c.fields) == expected
    assert c.record._fields == c.fields
    assert c.name == name.split("/")[1]


@pytest.mark.parametrize("name", ALL_TYPES)
def test_fields_are_the_flattened_type(name: str) -> None:
    c = codec(_type(name))
    assert c.fields == tuple(_flat_name(p) for p, _k in _layout(name))
    assert codec(_type(name)) is c  # compiled once
    assert isinstance(c, Codec) and c.msg_type is _type(name)


@pytest.mark.parametrize(("name", "fields"), [
    ("std_msgs/Header", ("stamp_sec", "stamp_nanosec", "frame_id")),
    ("builtin_interfaces/Time", ("sec", "nanosec")),
    ("rosgraph_msgs/Clock", ("clock_sec", "clock_nanosec")),
    ("diagnostic_msgs/KeyValue", ("key", "value")),
    ("geometry_msgs/Vector3Stamped",
     ("stamp_sec", "stamp_nanosec", "frame_id", "vector_x", "vector_y", "vector_z")),
    ("msbs_interfaces/PlantState",
     ("stamp_sec", "stamp_nanosec", "frame_id", "step", "position", "velocity", "current",
      "voltage", "em_force", "disturbance", "in_gap", "current_limited")),
    ("msbs_interfaces/DisturbanceEstimate",
     ("stamp_sec", "stamp_nanosec", "frame_id", "sample_index", "estimator",
      "position_filtered", "velocity", "acceleration", "em_force_estimate",
      "disturbance_estimate", "valid")),
])
def test_known_field_lists(name: str, fields: tuple[str, ...]) -> None:
    assert codec(_type(name)).fields == fields


# --------------------------------------------------------------------------- round trips

@pytest.mark.parametrize("name", ALL_TYPES)
@settings(max_examples=60, deadline=None, database=None)
@given(data=st.data())
def test_round_trip_random_values(name: str, data: st.DataObject) -> None:
    values = tuple(data.draw(_value_strategy(k), label=k) for k in _kinds(name))
    _check_round_trip(name, values)


@pytest.mark.parametrize("name", ALL_TYPES)
def test_round_trip_extreme_values(name: str) -> None:
    kinds = _kinds(name)
    rows = max(len(_EXTREMES[k]) for k in kinds) + 2
    for r in range(rows):
        # Shifted per field, so extremes meet in different combinations.
        values = tuple(_EXTREMES[k][(r + 3 * j) % len(_EXTREMES[k])]
                       for j, k in enumerate(kinds))
        _check_round_trip(name, values)
    lo = tuple(_EXTREMES[k][0] if k in _INT_RANGES else _EXTREMES[k][-1] for k in kinds)
    hi = tuple(_EXTREMES[k][1] for k in kinds)
    _check_round_trip(name, lo)
    _check_round_trip(name, hi)


def test_extremes_reach_the_integer_limits() -> None:
    # 2**64-1 in a uint64 and -2**31 in an int32, through rclpy both ways.
    name = "msbs_interfaces/PositionMeasurement"
    values = (-2**31, 2**32 - 1, "", 2**64 - 1, -math.inf, False)
    _check_round_trip(name, values)
    msg = deserialize_message(codec(_type(name)).pack(*values), _type(name))
    assert msg.sample_index == 18446744073709551615
    assert msg.header.stamp.sec == -2147483648


@pytest.mark.parametrize("name", [n for n in ALL_TYPES if "string" in _kinds(n)])
def test_round_trip_every_string_alignment(name: str) -> None:
    """Strings of 0..20 UTF-8 bytes (ASCII and multi-byte) in every string field, so every
    alignment of the fields after each string occurs."""
    kinds = _kinds(name)
    base = _sample(name)
    strings = [j for j, k in enumerate(kinds) if k == "string"]
    assert strings
    for lengths in itertools.product(range(21), repeat=min(len(strings), 2)):
        lengths = lengths + (lengths[-1],) * (len(strings) - len(lengths))
        values = list(base)
        for idx, (j, n) in enumerate(zip(strings, lengths, strict=True)):
            values[j] = _text_of_bytes(n, ascii_only=(sum(lengths) + idx) % 2 == 0)
            assert len(values[j].encode()) == n
        _check_round_trip(name, tuple(values))


def test_reference_writer_agrees_with_rclpy() -> None:
    """The reference CDR writer that the big-endian tests rely on is right (LE)."""
    for name in ALL_TYPES:
        values = _random_values(name, random.Random(name))
        ref, _mask = _reference_cdr(name, values)
        _assert_values(name, _from_msg(name, deserialize_message(ref, _type(name))), values)


# ----------------------------------------------------------------------------- big endian

def test_big_endian_position_measurement_by_hand() -> None:
    raw = bytes.fromhex(
        "00000000"            # CDR_BE encapsulation
        "fffffffe"            # stamp.sec = -2
        "3b9ac9ff"            # stamp.nanosec = 999999999
        "00000004" "63636400"  # frame_id "ccd" (4 bytes with the NUL), ends at 16
        "000000000000002a"    # sample_index 42 (at 16, aligned)
        "3ff8000000000000"    # position 1.5
        "01")                 # valid
    t = _type("msbs_interfaces/PositionMeasurement")
    rec = codec(t).unpack(raw)
    assert rec == (-2, 999999999, "ccd", 42, 1.5, True)
    assert rec.frame_id == "ccd" and rec.sample_index == 42 and rec.valid is True
    # rclpy reads the same bytes the same way.
    msg = deserialize_message(raw, t)
    assert (msg.header.stamp.sec, msg.sample_index, msg.position) == (-2, 42, 1.5)
    # frame_id "ab": one padding byte before the uint64.
    raw2 = bytes.fromhex("00000000" "00000001" "00000002" "00000003" "616200" "00"
                         "ffffffffffffffff" "7ff0000000000000" "00")
    assert codec(t).unpack(raw2) == (1, 2, "ab", 2**64 - 1, math.inf, False)


@pytest.mark.parametrize("name", ALL_TYPES)
def test_big_endian_every_type(name: str) -> None:
    rng = random.Random(f"be {name}")
    c = codec(_type(name))
    for _ in range(30):
        values = _random_values(name, rng)
        be, _mask = _reference_cdr(name, values, ">")
        rec = c.unpack(be)
        _assert_values(name, rec, values)
        assert c.pack(*rec) == _reference_cdr(name, values, "<")[0]  # re-packed as LE


# ------------------------------------------------------------------------ malformed input

def _pm() -> tuple[Codec, bytes]:
    c = codec(_type("msbs_interfaces/PositionMeasurement"))
    return c, c.pack(5, 6, "abc", 7, 0.5, True)


@pytest.mark.parametrize("raw", [b"", b"\x00", b"\x00\x01", b"\x00\x01\x00"],
                         ids=["empty", "1B", "2B", "3B"])
def test_no_encapsulation(raw: bytes) -> None:
    for name in ALL_TYPES:
        with pytest.raises(WireError) as exc:
            codec(_type(name)).unpack(raw)
        assert str(exc.value).startswith(f"{name.split('/')[1]}:")


@pytest.mark.parametrize("encapsulation", ["0002", "0003", "0006", "0007", "0009", "0100",
                                           "0101", "ffff", "1000"])
def test_wrong_encapsulation(encapsulation: str) -> None:
    c, good = _pm()
    raw = bytes.fromhex(encapsulation) + good[2:]
    with pytest.raises(WireError, match=r"^PositionMeasurement: not a CDR message"):
        c.unpack(raw)


@pytest.mark.parametrize("name", ALL_TYPES)
def test_every_truncation(name: str) -> None:
    c = codec(_type(name))
    for values in (_sample(name), _random_values(name, random.Random(name))):
        good = c.pack(*values)
        for n in range(len(good)):
            with pytest.raises(WireError) as exc:
                c.unpack(good[:n])
            assert str(exc.value).startswith(f"{c.name}:"), (n, str(exc.value))
        _assert_values(name, c.unpack(good), values)


@pytest.mark.parametrize("length", [5, 40, 41, 1000, 2**31, 2**32 - 1, 0])
def test_string_length_past_the_end_or_zero(length: int) -> None:
    c, good = _pm()
    assert good[12:16] == b"\x04\x00\x00\x00"  # frame_id's length field
    raw = good[:12] + struct.pack("<I", length) + good[16:]
    with pytest.raises(WireError, match=r"^PositionMeasurement: .*frame_id"):
        c.unpack(raw)


def test_string_without_its_nul() -> None:
    c, good = _pm()
    assert good[16:20] == b"abc\x00"
    with pytest.raises(WireError, match=r"^PositionMeasurement: .*frame_id.*NUL"):
        c.unpack(good[:19] + b"x" + good[20:])
    # A length that reaches exactly the last byte of the message (valid = 1, not NUL).
    with pytest.raises(WireError, match=r"^PositionMeasurement: .*frame_id"):
        c.unpack(good[:12] + struct.pack("<I", len(good) - 16) + good[16:])
    # The second string of DisturbanceEstimate.
    d = codec(_type("msbs_interfaces/DisturbanceEstimate"))
    raw = bytearray(d.pack(1, 2, "f", 3, "td", 0.0, 0.0, 0.0, 0.0, 0.0, True))
    i = raw.index(b"td\x00")
    raw[i + 2] = ord("!")
    with pytest.raises(WireError, match=r"^DisturbanceEstimate: .*estimator"):
        d.unpack(bytes(raw))


@pytest.mark.parametrize("bad", [b"\xff\xfe\xfd", b"\xe2\x82\x00"[:2] + b"a", b"\xc0\xaf\x41",
                                 b"\xed\xa0\x80"], ids=["ff", "cut", "overlong", "surrogate"])
def test_invalid_utf8(bad: bytes) -> None:
    c, good = _pm()
    raw = good[:16] + bad + good[19:]
    assert len(raw) == len(good)
    with pytest.raises(WireError, match=r"^PositionMeasurement: "):
        c.unpack(raw)


@settings(max_examples=400, deadline=None, database=None)
@given(name=st.sampled_from(ALL_TYPES), head=st.sampled_from([b"", b"\x00\x01\x00\x00",
                                                              b"\x00\x00\x00\x00"]),
       body=st.binary(max_size=80))
def test_fuzz_raises_only_wire_error(name: str, head: bytes, body: bytes) -> None:
    c = codec(_type(name))
    try:
        rec = c.unpack(head + body)
    except WireError as exc:
        assert str(exc).startswith(f"{c.name}:")
    else:
        assert type(rec) is c.record and len(rec) == len(c.fields)


@settings(max_examples=300, deadline=None, database=None)
@given(name=st.sampled_from(MSBS_TYPES), data=st.data())
def test_mutations_raise_only_wire_error(name: str, data: st.DataObject) -> None:
    c = codec(_type(name))
    raw = bytearray(c.pack(*_sample(name)))
    for _ in range(data.draw(st.integers(1, 4))):
        raw[data.draw(st.integers(4, len(raw) - 1))] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(raw)))
    try:
        rec = c.unpack(bytes(raw[:cut]))
    except WireError as exc:
        assert str(exc).startswith(f"{c.name}:")
    else:
        assert cut == len(raw) and type(rec) is c.record


# ------------------------------------------------------------------------------ pack errors

@pytest.mark.parametrize("name", MSBS_TYPES)
def test_pack_wrong_number_of_values(name: str) -> None:
    c = codec(_type(name))
    values = _sample(name)
    for wrong in ((), values[:-1], (*values, 0)):
        with pytest.raises(WireError) as exc:
            c.pack(*wrong)
        text = str(exc.value)
        assert text.startswith(f"{c.name}: {len(wrong)} values for {len(c.fields)} fields")
        assert all(f in text for f in c.fields)


_MISFITS: dict[str, list[Any]] = {
    **{k: [lo - 1, hi + 1, 1.5, "1", None] for k, (lo, hi) in _INT_RANGES.items()},
    "double": ["1.0", None, b"1", 1j],
    "float": ["1.0", None],
    "string": [None, 5, b"bytes", 1.5],
}


@pytest.mark.parametrize("name", ALL_TYPES)
def test_pack_misfit_raises_wire_error(name: str) -> None:
    """Every misfit value in every field: WireError naming the type (and some field)."""
    c = codec(_type(name))
    base = _sample(name)
    checked = 0
    for j, kind in enumerate(_kinds(name)):
        for bad in _MISFITS.get(kind, []):
            values = base[:j] + (bad,) + base[j + 1:]
            with pytest.raises(WireError) as exc:
                c.pack(*values)
            assert str(exc.value).startswith(f"{c.name}: value ")
            assert any(f" for {f} does not fit" in str(exc.value) for f in c.fields)
            checked += 1
    assert checked or set(_kinds(name)) == {"boolean"}


def test_pack_misfit_names_the_field() -> None:
    wrong = []
    for name in ALL_TYPES:
        c = codec(_type(name))
        base = _sample(name)
        for j, kind in enumerate(_kinds(name)):
            for bad in _MISFITS.get(kind, []):
                with pytest.raises(WireError) as exc:
                    c.pack(*(base[:j] + (bad,) + base[j + 1:]))
                if f"value {bad!r} for {c.fields[j]} does not fit" not in str(exc.value):
                    wrong.append(f"{c.name}.{c.fields[j]}={bad!r}: {exc.value}")
    assert not wrong, f"{len(wrong)} misnamed, e.g. {wrong[:3]}"


def test_pack_negative_uint64_and_str_for_double() -> None:
    c = codec(_type("msbs_interfaces/PositionMeasurement"))
    with pytest.raises(WireError, match=r"^PositionMeasurement: value -1 for sample_index"):
        c.pack(0, 0, "", -1, 0.0, True)
    with pytest.raises(WireError, match=r"^PositionMeasurement: value '1.5' for position"):
        c.pack(0, 0, "", 0, "1.5", True)
    with pytest.raises(WireError, match=r"^PositionMeasurement: value None for frame_id"):
        c.pack(0, 0, None, 0, 0.0, True)
    with pytest.raises(WireError, match=r"^PositionMeasurement: value 2147483648 for stamp_sec"):
        c.pack(2**31, 0, "", 0, 0.0, True)


def test_pack_unencodable_string() -> None:
    c = codec(_type("msbs_interfaces/PositionMeasurement"))
    with pytest.raises(WireError, match=r"frame_id"):
        c.pack(0, 0, "\ud800", 0, 0.0, True)


def test_pack_float32_overflow() -> None:
    c = codec(_type("std_msgs/Float32"))
    with pytest.raises(WireError, match=r"^Float32: .*data"):
        c.pack(1e300)


# ----------------------------------------------------------------------- types without one

@pytest.mark.parametrize(("name", "field"), [
    ("std_msgs/Float64MultiArray", "dim"),
    ("diagnostic_msgs/DiagnosticArray", "status"),
    ("diagnostic_msgs/DiagnosticStatus", "values"),
    ("geometry_msgs/PoseWithCovariance", "covariance"),
    ("std_msgs/UInt8MultiArray", "dim"),
])
def test_sequence_and_array_fields_have_no_codec(name: str, field: str) -> None:
    with pytest.raises(TypeError, match=rf"\.{field}: .* has no wire codec"):
        Codec(_type(name))
    with pytest.raises(TypeError):
        codec(_type(name))


# ------------------------------------------------------------------------ through ROS 2

def _qos() -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def _ros_values(name: str) -> tuple[Any, ...]:
    """Seeded values with non-ASCII strings, 2**64-1 in every uint64, the first double NaN
    and the last -inf."""
    values = list(_random_values(name, random.Random(f"ros {name}")))
    kinds = _kinds(name)
    for j, k in enumerate(kinds):
        if k == "string":
            values[j] = "ccd/ünï €😀"[: 3 + j]
        elif k == "uint64":
            values[j] = 2**64 - 1
    doubles = [j for j, k in enumerate(kinds) if k == "double"]
    if doubles:
        values[doubles[0]], values[doubles[-1]] = math.nan, -math.inf
    return tuple(values)


@pytest.fixture
def passive_node(ros_context: Any) -> Iterator[Node]:
    """A node no executor spins, for Polled inputs (as LoopNode.polled makes one)."""
    node = Node("wire_test_inputs", context=ros_context, enable_rosout=False,
                start_parameter_services=False)
    yield node
    node.destroy_node()


def test_typed_publish_taken_by_polled(make_node: Callable[..., Any], passive_node: Node,
                                       spin_until: Callable[..., bool]) -> None:
    node = make_node("wire_test_typed_pub")
    pubs, inputs, sent = {}, {}, {}
    for name in MSBS_TYPES:
        topic = f"/wire_test/typed/{name.split('/')[1]}"
        pubs[name] = node.create_publisher(_type(name), topic, _qos())
        inputs[name] = graph.Polled(passive_node, _type(name), topic, _qos())
    assert spin_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs.values()))
    assert all(i.get_publisher_count() == 1 for i in inputs.values())
    for name, pub in pubs.items():
        sent[name] = _ros_values(name)
        pub.publish(_to_msg(name, sent[name]))
    got: dict[str, Any] = {}

    def poll() -> bool:
        for name, inp in inputs.items():
            if name not in got and (rec := inp.take()) is not None:
                got[name] = rec
        return len(got) == len(inputs)

    assert spin_until(poll), f"received only {sorted(got)}"
    for name, rec in got.items():
        assert type(rec) is codec(_type(name)).record
        _assert_values(name, rec, sent[name])
        assert inputs[name].malformed == 0 and inputs[name].received_ns > 0
        assert inputs[name].take() is None
    ps = got["msbs_interfaces/PlantState"]
    assert ps.step == 2**64 - 1 and ps.frame_id == sent["msbs_interfaces/PlantState"][2]


def test_packed_bytes_received_typed(make_node: Callable[..., Any], passive_node: Node,
                                     spin_until: Callable[..., bool]) -> None:
    pub_node = make_node("wire_test_raw_pub")
    sub_node = make_node("wire_test_typed_sub")
    got: dict[str, Any] = {}
    pubs, raws, sent = {}, {}, {}
    for name in MSBS_TYPES:
        topic = f"/wire_test/raw/{name.split('/')[1]}"
        pubs[name] = pub_node.create_publisher(_type(name), topic, _qos())
        sub_node.create_subscription(_type(name), topic,
                                     lambda m, n=name: got.setdefault(n, m), _qos())
        raws[name] = graph.Polled(passive_node, _type(name), topic, _qos())
    assert spin_until(lambda: all(p.get_subscription_count() >= 2 for p in pubs.values()))
    for name, pub in pubs.items():
        sent[name] = _ros_values(name)
        pub.publish(codec(_type(name)).pack(*sent[name]))
    assert spin_until(lambda: len(got) == len(pubs)), f"received only {sorted(got)}"
    for name, msg in got.items():
        assert isinstance(msg, _type(name))
        _assert_values(name, _from_msg(name, msg), sent[name])
        rec = raws[name].take()
        assert rec is not None
        _assert_values(name, rec, sent[name])


def test_polled_skips_a_malformed_message(make_node: Callable[..., Any], passive_node: Node,
                                          spin_until: Callable[..., bool]) -> None:
    node = make_node("wire_test_bad_pub")
    name = "msbs_interfaces/PositionMeasurement"
    topic = "/wire_test/malformed"
    errors: list[tuple[str, Exception]] = []
    pub = node.create_publisher(_type(name), topic, _qos())
    inp = graph.Polled(passive_node, _type(name), topic, _qos(),
                       lambda t, e: errors.append((t, e)))
    assert spin_until(lambda: pub.get_subscription_count() >= 1)
    good = codec(_type(name)).pack(1, 2, "ok", 3, 4.5, True)
    pub.publish(good[:-3])  # truncated
    pub.publish(good)
    got: list[Any] = []

    def poll() -> bool:
        rec = inp.take()
        if rec is not None:
            got.append(rec)
        return bool(got)

    assert spin_until(poll)
    rec = got[0]
    assert rec == (1, 2, "ok", 3, 4.5, True)
    assert inp.malformed == 1
    assert len(errors) == 1 and errors[0][0] == topic
    assert isinstance(errors[0][1], WireError)
    assert str(errors[0][1]).startswith("PositionMeasurement:")
