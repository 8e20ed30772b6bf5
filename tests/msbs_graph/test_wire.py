"""msbs_graph.wire: the CDR codec of the loop messages against rclpy.serialization.

Round trips both ways with random and extreme values for every type of wire_cases (the
serialized length equal to rclpy's, the bytes equal to an independent reference CDR
writer and to rclpy's outside the padding, which rclpy may leave uninitialised), every
string alignment, and big-endian input.
"""

from __future__ import annotations

import itertools
import math
import random

import pytest
import rclpy  # noqa: F401 - a missing rclpy fails, never skips
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message
from wire_cases import (
    _EXTREMES,
    _INT_RANGES,
    ALL_TYPES,
    _assert_values,
    _check_round_trip,
    _from_msg,
    _kinds,
    _random_values,
    _reference_cdr,
    _sample,
    _text_of_bytes,
    _type,
    _value_strategy,
)

from msbs_graph.wire import codec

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
        values = tuple(_EXTREMES[k][(r + 3 * j) % len(_EXTREMES[k])] for j, k in enumerate(kinds))
        _check_round_trip(name, values)
    lo = tuple(_EXTREMES[k][0] if k in _INT_RANGES else _EXTREMES[k][-1] for k in kinds)
    hi = tuple(_EXTREMES[k][1] for k in kinds)
    _check_round_trip(name, lo)
    _check_round_trip(name, hi)


def test_extremes_reach_the_integer_limits() -> None:
    # 2**64-1 in a uint64 and -2**31 in an int32, through rclpy both ways.
    name = "msbs_interfaces/PositionMeasurement"
    values = (-(2**31), 2**32 - 1, "", 2**64 - 1, -math.inf, False)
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
        "00000000"  # CDR_BE encapsulation
        "fffffffe"  # stamp.sec = -2
        "3b9ac9ff"  # stamp.nanosec = 999999999
        "00000004"
        "63636400"  # frame_id "ccd" (4 bytes with the NUL), ends at 16
        "000000000000002a"  # sample_index 42 (at 16, aligned)
        "3ff8000000000000"  # position 1.5
        "01"
    )  # valid
    t = _type("msbs_interfaces/PositionMeasurement")
    rec = codec(t).unpack(raw)
    assert rec == (-2, 999999999, "ccd", 42, 1.5, True)
    assert rec.frame_id == "ccd" and rec.sample_index == 42 and rec.valid is True
    # rclpy reads the same bytes the same way.
    msg = deserialize_message(raw, t)
    assert (msg.header.stamp.sec, msg.sample_index, msg.position) == (-2, 42, 1.5)
    # frame_id "ab": one padding byte before the uint64.
    raw2 = bytes.fromhex(
        "0000000000000001000000020000000361620000ffffffffffffffff7ff000000000000000"
    )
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
