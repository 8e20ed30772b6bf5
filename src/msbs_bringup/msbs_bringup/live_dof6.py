"""The 6-DOF loop's live view (`live_view` with `dof:=6`, msbs_bringup.live_view_node):
the topics of the 6-DOF graph (docs/model-6dof.md Section 15), each as its ROS message, and
every axis's deviation from its reference.

Served, decimated as the one-axis view (the newest message of each topic per tick):

- /msbs/sixdof/plant/state: the true pose (pose.position x, y, z; pitch, yaw; roll), the
  twist, the ten coil currents and voltages applied, the load applied (load_axes: f_d
  along -x, F_y, F_z, M_pitch, M_yaw), in_gap;
- /msbs/sixdof/coil/currents: the ten measured currents;
- /msbs/sixdof/c1/pose: C1's sampled pose (x, y, z, pitch, yaw; null where invalid);
- /msbs/sixdof/estimator/wrench: the estimates per axis (estimate[0]: the x-axis
  disturbance estimate f_d_hat, Eqs. 19-24 on x), em_force;
- /msbs/sixdof/controller/commands: the ten voltage commands, the current references, the
  demanded and achieved wrench, the pose reference in force (target[5]), status;
- /msbs/sixdof/safety: the plant's latch; /msbs/sixdof/balance/wrench: the balance's
  measured wrench, where a 6-DOF balance publishes one;
- /msbs/live/sixdof/deviation (computed here): per axis x, y, z, pitch, yaw the position
  (the plant's true pose, else C1's sample, as on a rig), the reference (the command's
  `target`) and their difference, with the step each came from (`step`, `target_step`:
  the newest of each topic, which may be a step apart in real time).

The condition number of the K table is on no loop topic: the plant, the estimator and the
controller report `condition_number_max` in their 1 Hz /diagnostics, which the view
forwards whole.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from geometry_msgs.msg import WrenchStamped

from msbs import topics
from msbs_bringup.live_json import Derived, JsonMsg, View, header_schema
from msbs_graph.safety import SIXDOF_SAFETY
from msbs_interfaces.msg import (
    CoilCommands,
    CoilCurrents,
    PoseMeasurement,
    SafetyState,
    SixDofPlantState,
    WrenchEstimate,
)

__all__ = ["AXES", "DEVIATION", "DEVIATION_SCHEMA", "SAFETY", "SOURCES", "VIEW", "deviation"]

AXES = ("x", "y", "z", "pitch", "yaw")  # the five suspended axes, the command's order
DEVIATION = "/msbs/live/sixdof/deviation"
SAFETY = SIXDOF_SAFETY  # the plant's latch (msbs_graph.safety, the topic's one definition)

SOURCES: tuple[tuple[str, type], ...] = (
    (topics.SIXDOF_STATE, SixDofPlantState),
    (topics.SIXDOF_CURRENT, CoilCurrents),
    (topics.SIXDOF_POSE, PoseMeasurement),
    (topics.SIXDOF_ESTIMATE, WrenchEstimate),
    (topics.SIXDOF_COMMAND, CoilCommands),
    (SAFETY, SafetyState),
    (topics.SIXDOF_BALANCE, WrenchStamped),
)

_NUMBER = {"type": ["number", "null"]}
_UNITS = {"x": "m", "y": "m", "z": "m", "pitch": "rad", "yaw": "rad"}
DEVIATION_SCHEMA: dict[str, Any] = {
    "title": "msbs/live/SixDofDeviation",
    "type": "object",
    "properties": {
        "header": header_schema(),
        "step": {"type": "integer", "description": "step of the position"},
        "target_step": {"type": "integer", "description": "step of the reference"},
        "position_source": {"type": "string", "enum": ["plant state", "C1 sample"]},
        **{
            axis: {
                "type": "object",
                "description": f"{axis} [{unit}]: position, reference, position - reference",
                "properties": {"position": _NUMBER, "target": _NUMBER, "deviation": _NUMBER},
                "required": ["position", "target", "deviation"],
            }
            for axis, unit in _UNITS.items()
        },
    },
    "required": ["header", "step", "target_step", "position_source", *AXES],
}


def _pose(msg: JsonMsg, state: bool) -> list[Any]:
    """x, y, z, pitch, yaw of a plant state (its true pose) or a C1 sample."""
    p = msg["pose"]["position"] if state else msg["position"]
    return [p["x"], p["y"], p["z"], msg["pitch"], msg["yaw"]]


def deviation(last: Mapping[str, JsonMsg | None]) -> JsonMsg | None:
    """Every axis's position - reference of the newest position (the plant's state,
    else C1's sample) and the newest command's `target`; None until both came."""
    state = last[topics.SIXDOF_STATE]
    pos, source, step = state, "plant state", "step"
    if pos is None:
        pos, source, step = last[topics.SIXDOF_POSE], "C1 sample", "sample_index"
    cmd = last[topics.SIXDOF_COMMAND]
    if pos is None or cmd is None:
        return None
    out: JsonMsg = {
        "header": pos["header"],
        "step": pos[step],
        "target_step": cmd["sample_index"],
        "position_source": source,
    }
    for axis, x, r in zip(AXES, _pose(pos, state is not None), cmd["target"], strict=True):
        out[axis] = {
            "position": x,
            "target": r,
            "deviation": None if x is None or r is None else x - r,
        }
    return out


VIEW = View(
    "6-DOF",
    SOURCES,
    (
        Derived(
            DEVIATION,
            DEVIATION_SCHEMA,
            frozenset((topics.SIXDOF_STATE, topics.SIXDOF_POSE, topics.SIXDOF_COMMAND)),
            deviation,
        ),
    ),
)
