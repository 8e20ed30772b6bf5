"""msbs_graph.wire: the flattened field list of every codec (against the .msg files and
the nested types), and the types that have no codec (sequences: TypeError); a fixed-size
array of primitives is a field per element.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import rclpy  # noqa: F401 - a missing rclpy fails, never skips
from wire_cases import (
    ALL_TYPES,
    MSBS_TYPES,
    MSG_DIR,
    _flat_name,
    _layout,
    _type,
)

from msbs_graph.wire import Codec, codec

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
        elif kind.endswith("]"):  # a fixed-size array: a field per element
            names += [f"{field}_{j}" for j in range(int(kind[:-1].split("[")[1]))]
        else:
            names.append(field)
    return names


def test_every_msg_file_is_covered() -> None:
    assert len(MSBS_TYPES) >= 5
    assert {
        "msbs_interfaces/CoilCommand",
        "msbs_interfaces/CoilCurrent",
        "msbs_interfaces/DisturbanceEstimate",
        "msbs_interfaces/PlantState",
        "msbs_interfaces/PositionMeasurement",
    } <= set(MSBS_TYPES)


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


@pytest.mark.parametrize(
    ("name", "fields"),
    [
        ("std_msgs/Header", ("stamp_sec", "stamp_nanosec", "frame_id")),
        ("builtin_interfaces/Time", ("sec", "nanosec")),
        ("rosgraph_msgs/Clock", ("clock_sec", "clock_nanosec")),
        ("diagnostic_msgs/KeyValue", ("key", "value")),
        (
            "geometry_msgs/Vector3Stamped",
            ("stamp_sec", "stamp_nanosec", "frame_id", "vector_x", "vector_y", "vector_z"),
        ),
        (
            "msbs_interfaces/PlantState",
            (
                "stamp_sec",
                "stamp_nanosec",
                "frame_id",
                "step",
                "position",
                "velocity",
                "current",
                "voltage",
                "em_force",
                "disturbance",
                "in_gap",
                "current_limited",
            ),
        ),
        (
            "msbs_interfaces/DisturbanceEstimate",
            (
                "stamp_sec",
                "stamp_nanosec",
                "frame_id",
                "sample_index",
                "estimator",
                "position_filtered",
                "velocity",
                "acceleration",
                "em_force_estimate",
                "disturbance_estimate",
                "valid",
            ),
        ),
    ],
)
def test_known_field_lists(name: str, fields: tuple[str, ...]) -> None:
    assert codec(_type(name)).fields == fields


# ----------------------------------------------------------------------- types without one


@pytest.mark.parametrize(
    ("name", "field"),
    [
        ("std_msgs/Float64MultiArray", "dim"),
        ("diagnostic_msgs/DiagnosticArray", "status"),
        ("diagnostic_msgs/DiagnosticStatus", "values"),
        ("std_msgs/UInt8MultiArray", "dim"),
    ],
)
def test_sequence_fields_have_no_codec(name: str, field: str) -> None:
    with pytest.raises(TypeError, match=rf"\.{field}: .* has no wire codec"):
        Codec(_type(name))
    with pytest.raises(TypeError):
        codec(_type(name))


def test_a_fixed_size_array_is_a_field_per_element() -> None:
    # geometry_msgs/PoseWithCovariance's float64[36] covariance, after the pose.
    c = codec(_type("geometry_msgs/PoseWithCovariance"))
    assert c.fields[7:] == tuple(f"covariance_{j}" for j in range(36))
    assert len(c.pack(*range(43))) == 4 + 43 * 8
