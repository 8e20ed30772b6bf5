"""Known messages of the loop's topics for the bag tests (tests/msbs_bag/test_bag.py) and
the recorder's (tests/msbs_bringup/test_recorder.py): every scalar field of message number
k a known function of k, built from the typestore's field list."""

from __future__ import annotations

import math

from rosbags.interfaces import Nodetype

TOPICS = {
    "/msbs/plant/state": "msbs_interfaces/msg/PlantState",
    "/msbs/sensors/position": "msbs_interfaces/msg/PositionMeasurement",
    "/msbs/sensors/current": "msbs_interfaces/msg/CoilCurrent",
    "/msbs/estimator/disturbance": "msbs_interfaces/msg/DisturbanceEstimate",
    "/msbs/controller/command": "msbs_interfaces/msg/CoilCommand",
}


def _header(store, k: int):
    time = store.types["builtin_interfaces/msg/Time"]
    header = store.types["std_msgs/msg/Header"]
    return header(stamp=time(sec=100 + k, nanosec=500_000 * k), frame_id="rod")


def field_value(kind: str, index: int, k: int) -> object:
    """Known value of the index-th field of message number k (NaN at k == 2 for floats)."""
    if kind.startswith("float"):
        return math.nan if k == 2 else 0.125 * (index + 1) * k - index
    if kind == "bool":
        return (k + index) % 3 == 0
    if kind == "string":
        return ("td", "leso", "")[(k + index) % 3]
    if kind in ("uint8", "byte", "char"):
        return (k + index) % 4
    return 1000 * index + k  # wider integers


def make_message(store, msgtype: str, k: int):
    """Message number k of msgtype, every scalar field a known function of k.

    Built from the typestore's field list, so fields added to the .msg files
    are covered without editing this test.
    """
    values: dict[str, object] = {}
    for index, (name, (node, arg)) in enumerate(store.fielddefs[msgtype][1]):
        if arg == "std_msgs/msg/Header":
            values[name] = _header(store, k)
        elif node == Nodetype.BASE:
            values[name] = field_value(arg[0], index, k)
        else:
            raise AssertionError(f"test needs a value for {msgtype}.{name} ({arg})")
    return store.types[msgtype](**values)
