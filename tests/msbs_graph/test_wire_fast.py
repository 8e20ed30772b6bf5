"""msbs_graph.wire's fast paths (one compiled struct per string values packed and per string
length unpacked) against its general path: the same bytes and the same records for every
type of wire_cases, past the number of string values a codec compiles for (FAST_KEYS), and
the general path still judges what is amiss.
"""

from __future__ import annotations

import math
import random

import pytest
import rclpy  # noqa: F401 - a missing rclpy fails, never skips
from wire_cases import ALL_TYPES, _kinds, _random_values, _type

from msbs_graph import wire
from msbs_graph.wire import FAST_KEYS, WireError


def _same_record(a: tuple[object, ...], b: tuple[object, ...]) -> bool:
    """Field for field equal and of the same type (NaN equal to NaN)."""
    return len(a) == len(b) and all(
        type(x) is type(y)
        and (
            x == y
            or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))
        )
        for x, y in zip(a, b, strict=True)
    )


@pytest.mark.parametrize("name", ALL_TYPES)
def test_fast_pack_and_unpack_equal_the_general_path(name: str) -> None:
    codec = wire.Codec(_type(name))  # a fresh codec: its caches start empty
    rng = random.Random(name)
    for _ in range(FAST_KEYS + 40):  # past the compiled keys: the general path goes on
        values = _random_values(name, rng)
        raw = codec.pack(*values)
        assert raw == codec._pack(values)
        assert _same_record(codec.unpack(raw), codec._unpack(raw))
    assert len(codec._packers) <= FAST_KEYS and len(codec._unpackers) <= FAST_KEYS


@pytest.mark.parametrize("name", [n for n in ALL_TYPES if _kinds(n).count("string") == 1])
def test_fast_unpack_leaves_what_is_amiss_to_the_general_path(name: str) -> None:
    codec = wire.Codec(_type(name))
    values = list(_random_values(name, random.Random(1)))
    values[_kinds(name).index("string")] = "frame"
    raw = codec.pack(*values)
    codec.unpack(raw)  # compiles the struct of this string's length
    at = codec._length_at
    no_nul = raw[: at + 4 + 5] + b"x" + raw[at + 4 + 6 :]
    with pytest.raises(WireError, match="lacks its NUL"):
        codec.unpack(no_nul)
    with pytest.raises(WireError):
        codec.unpack(raw[:-1] if len(raw) > at + 10 else raw[: at + 6])
    bad_utf8 = raw[: at + 4] + b"\xff" + raw[at + 5 :]
    with pytest.raises(WireError):
        codec.unpack(bad_utf8)
