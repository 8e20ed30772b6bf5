"""msbs_graph.parameters.ros_value: every value, written as `-p name:=value`, is read back
by rcl as the same value of the same type (a node's argv from `msbs run`, a parameter
file run back with --params-file)."""

from __future__ import annotations

import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter

from msbs.params import Value
from msbs_graph.parameters import ros_value

CASES: dict[str, Value] = {
    "empty": "",  # calibration_file's default: `-p calibration_file:=` is a parse error
    "text": "coil.yaml",
    "quote": "it's",
    "looks_bool": "true",
    "looks_int": "3",
    "looks_float": "1e-3",
    "looks_null": "null",
    "flag": True,
    "count": 7,
    "gain": 1200.0,
}


def test_every_value_is_read_back_as_itself() -> None:
    argv = ["node", "--ros-args"]
    for name, value in CASES.items():
        argv += ["-p", f"{name}:={ros_value(value)}"]
    context = Context()
    rclpy.init(args=argv, context=context)
    try:
        node = rclpy.create_node("ros_value_check", context=context)
        for name, value in CASES.items():
            kind = Parameter.Type.from_parameter_value(value)
            got = node.declare_parameter(name, kind).value
            assert got == value and type(got) is type(value), (name, ros_value(value), got)
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
