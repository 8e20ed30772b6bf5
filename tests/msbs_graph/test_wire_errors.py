"""msbs_graph.wire: malformed input (encapsulation, truncation, string lengths and NULs,
invalid UTF-8, fuzzed and mutated bytes) and misfit values to pack raise WireError
naming the type and what was wrong, never anything else.
"""

from __future__ import annotations

import random
import struct
from typing import Any

import pytest
import rclpy  # noqa: F401 - a missing rclpy fails, never skips
from hypothesis import given, settings
from hypothesis import strategies as st
from wire_cases import (
    _INT_RANGES,
    ALL_TYPES,
    MSBS_TYPES,
    _assert_values,
    _kinds,
    _random_values,
    _sample,
    _type,
)

from msbs_graph.wire import Codec, WireError, codec

# ------------------------------------------------------------------------ malformed input


def _pm() -> tuple[Codec, bytes]:
    c = codec(_type("msbs_interfaces/PositionMeasurement"))
    return c, c.pack(5, 6, "abc", 7, 0.5, True)


@pytest.mark.parametrize(
    "raw", [b"", b"\x00", b"\x00\x01", b"\x00\x01\x00"], ids=["empty", "1B", "2B", "3B"]
)
def test_no_encapsulation(raw: bytes) -> None:
    for name in ALL_TYPES:
        with pytest.raises(WireError) as exc:
            codec(_type(name)).unpack(raw)
        assert str(exc.value).startswith(f"{name.split('/')[1]}:")


@pytest.mark.parametrize(
    "encapsulation", ["0002", "0003", "0006", "0007", "0009", "0100", "0101", "ffff", "1000"]
)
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


@pytest.mark.parametrize(
    "bad",
    [b"\xff\xfe\xfd", b"\xe2\x82\x00"[:2] + b"a", b"\xc0\xaf\x41", b"\xed\xa0\x80"],
    ids=["ff", "cut", "overlong", "surrogate"],
)
def test_invalid_utf8(bad: bytes) -> None:
    c, good = _pm()
    raw = good[:16] + bad + good[19:]
    assert len(raw) == len(good)
    with pytest.raises(WireError, match=r"^PositionMeasurement: "):
        c.unpack(raw)


@settings(max_examples=400, deadline=None, database=None)
@given(
    name=st.sampled_from(ALL_TYPES),
    head=st.sampled_from([b"", b"\x00\x01\x00\x00", b"\x00\x00\x00\x00"]),
    body=st.binary(max_size=80),
)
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
            values = (*base[:j], bad, *base[j + 1 :])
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
                    c.pack(*((*base[:j], bad, *base[j + 1 :])))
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
