"""The 6-DOF graph's messages (msbs_interfaces, docs/model-6dof.md Section 15): built by
rclpy with their fixed-size vectors, and what rclpy serialises the bag reader's typestore
(msbs_bag.msgtypes) reads back field for field."""

from __future__ import annotations

import math

import pytest
from rclpy.serialization import serialize_message

from msbs_bag.msgtypes import typestore
from msbs_interfaces.msg import (
    CoilCommands,
    CoilCurrents,
    PoseMeasurement,
    SixDofPlantState,
    WrenchEstimate,
)


def _pose() -> PoseMeasurement:
    m = PoseMeasurement(
        sample_index=7, pitch=0.01, yaw=-0.02, valid=[True, True, False, True, True]
    )
    m.position.x, m.position.y, m.position.z = 0.12, 1e-3, math.nan
    return m


def _command() -> CoilCommands:
    return CoilCommands(
        sample_index=8,
        voltage=[float(k) for k in range(10)],
        current_reference=[0.5 * k for k in range(10)],
        demand=[0.1, 0.0, 0.7, 0.0, 1e-3],
        achieved=[0.1, 0.0, 0.7, 0.0, 1e-3],
        unmet=True,
        status=CoilCommands.STATUS_INVALID_INPUT,
        target=[0.12, 0.0, 0.0, 0.0, 0.0],
    )


def _estimate() -> WrenchEstimate:
    m = WrenchEstimate(estimator="td", estimate=[0.3, 0.0, 0.0, 0.0, 0.0])
    m.estimated = [True, False, False, False, False]
    m.load.force.x = -0.3
    return m


def _state() -> SixDofPlantState:
    m = SixDofPlantState(step=9, roll=1e-4, current=[4.9] * 10, in_gap=True)
    m.pose.position.x = 0.12
    m.pose.orientation.w, m.pose.orientation.y = math.cos(0.005), math.sin(0.005)
    m.twist.angular.y = 0.2
    m.em_wrench.force.z = 0.697
    m.load_axes = [0.3, 0.0, 0.0, 0.0, 0.0]
    m.current_limited = [False] * 9 + [True]
    return m


@pytest.mark.parametrize(
    "build",
    [_pose, lambda: CoilCurrents(sample_index=3, current=[1.0] * 10, valid=True), _command,
     _estimate, _state],
)  # fmt: skip
def test_rclpy_writes_what_the_bag_typestore_reads(build: object) -> None:
    assert callable(build)
    msg = build()
    name = f"msbs_interfaces/msg/{type(msg).__name__}"
    back = typestore().deserialize_cdr(serialize_message(msg), name)
    _same(msg, back, name)


def _same(ros: object, bag: object, where: str) -> None:
    """Every field of the rclpy message equals the typestore's, recursively."""
    for field in ros.get_fields_and_field_types():  # type: ignore[attr-defined]
        a, b = getattr(ros, field), getattr(bag, field)
        if hasattr(a, "get_fields_and_field_types"):
            _same(a, b, f"{where}.{field}")
        elif isinstance(a, float):
            assert a == b or (math.isnan(a) and math.isnan(b)), f"{where}.{field}"
        elif isinstance(a, str | int | bool):
            assert a == b, f"{where}.{field}"
        else:  # fixed-size vectors: numpy arrays on both sides
            assert len(a) == len(b) and [x == y for x, y in zip(a, b, strict=True)], field
            assert list(a) == list(b), f"{where}.{field}"


def test_vectors_have_their_sizes() -> None:
    """Ten coils and five axes by definition (rclpy itself does not check a size given)."""
    assert len(CoilCurrents().current) == 10 and len(CoilCommands().voltage) == 10
    assert len(CoilCommands().demand) == 5 and len(PoseMeasurement().valid) == 5
    assert len(WrenchEstimate().valid) == 5 and len(SixDofPlantState().current_limited) == 10
