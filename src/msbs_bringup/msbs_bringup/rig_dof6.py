"""`msbs run --dof 6 --rig HOST:PORT`: what the real-time 6-DOF run (run_dof6_realtime)
judges when the 6-DOF bridge (sixdof_hardware_bridge, node `plant`; docs/bridge.md, "The
6-DOF bridge") stands in for sixdof_plant_sim and sixdof_pose_sensor.

A rig does not know the rod's true pose, only C1's measurement of it (x, y, z, pitch,
yaw, each with its validity); the bridge's SixDofPlantState carries that, the ten
measured currents and the voltages the rig applied, with NaN for what is not measured
(the twist, roll, the wrenches and the loads). So on a rig:
- the run's pose (its swings, deviations, whether it stayed in the gap) is C1's measured
  pose, an invalid axis carrying its last valid value forward (counted: `pose_invalid`);
  roll, the roll rate and the loads are not measured (null in the JSON, never NaN), nor is
  the 6-DOF balance's accuracy against the true loads;
- "in the gap" is the rig's own OUT_OF_GAP status bit (the state's `in_gap`);
- the voltages are the ones the rig applied (the states', as in simulation);
- the plant side's verdict is the bridge's final report: its coil guard (e-stop latch and
  reason, safe steps, watchdog trips; the rig's own e-stop reaches it as the link's latch)
  and its late commands: the samples the bridge answered itself because the controller's
  command was not in (`held`, of `forwarded + held` samples), against --late-limit;
- a rig the bridge refuses (another protocol version, another coil count: the bridge's
  `refusal`) ends the run before step 0 with exit 2, its reason named (`Refused`).
The rig steps from whenever it started: the run is the --duration of steps from the first
state the runner saw (`rebase`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from msbs.topics import SIXDOF_POSE, SIXDOF_STATE
from msbs_bringup.run_dof6 import _Monitor, _series

__all__ = [
    "NOT_MEASURED",
    "Refused",
    "judged_report",
    "rebase",
    "refusal",
    "rig_record",
    "series",
    "strict",
]

# The result's figures a rig does not measure (null in the JSON).
NOT_MEASURED = ("roll", "roll_rate", "loads", "balance")
# The bridge's report fields the run's `rig` record keeps (RigLink6's counters, the link).
_RIG_KEYS = (
    "rig",
    "state",
    "session",
    "refusal",
    "rig_status",
    "last_step",
    "u_max",
    "forwarded",
    "held",
    "stale_markers",
    "bad_commands",
    "command_publishers",
    "samples",
    "received",
    "commands_sent",
    "bad_tag",
    "missed_steps",  # samples that never came (RigLink6): a loss is never silent
)


class Refused(str):
    """Why the rig was refused before step 0 (run_dof6_realtime: exit 2)."""


def refusal(diagnostics: Mapping[str, Mapping[str, str]]) -> Refused | None:
    """The bridge's refusal of the rig (its report's `refusal`, `last_transition_error`),
    or None while it has none."""
    plant = diagnostics.get("plant", {})
    for key in ("refusal", "last_transition_error"):
        why = plant.get(key, "none").strip()
        if why and why != "none":
            return Refused(f"the 6-DOF bridge refused the rig at {plant.get('rig', '?')}: {why}")
    return None


def rebase(monitor: _Monitor, first: int) -> None:
    """Renumber every topic the monitor kept from step `first` on as steps 0, 1, ... (the
    stamps and the records stay as they came)."""
    for topic, got in monitor.got.items():
        monitor.got[topic] = {k - first: v for k, v in got.items() if k >= first}


def series(monitor: _Monitor, n: int) -> tuple[dict[str, np.ndarray], int]:
    """The run's series of steps 0..n-1 (run_dof6._series's names) on a rig (module
    docstring), and how many of C1's axis samples were invalid."""
    out = _series(monitor, n)
    measured = monitor.series(SIXDOF_POSE, "position_x", 5, n)
    valid = monitor.series(SIXDOF_POSE, "valid_0", 5, n) > 0.5
    pose = np.where(valid, measured, np.nan)
    for k in range(1, n):  # an invalid axis: its last valid value
        gone = ~np.isfinite(pose[k])
        pose[k, gone] = pose[k - 1, gone]
    out["pose"] = pose
    out["measured"] = measured
    nan = np.full(n, math.nan)
    out["roll"] = nan
    out["angular_velocity"] = np.full((n, 3), math.nan)
    out["loads"] = np.full((n, 5), math.nan)
    in_gap = monitor.series(SIXDOF_STATE, "in_gap", 1, n)[:, 0] > 0.5
    out["in_gap"] = in_gap
    return out, int((~valid).sum())


def judged_report(plant: Mapping[str, str]) -> dict[str, str]:
    """The bridge's final report with the plant's `step` and `late_commands` as the
    verdict reads them (msbs_report.verdict): its samples (`forwarded + held`) and the
    ones it answered for the late controller (`held`)."""
    out = dict(plant)
    forwarded, held = _count(plant, "forwarded"), _count(plant, "held")
    out.setdefault("step", str(forwarded + held))
    out.setdefault("late_commands", str(held))
    return out


def rig_record(address: str, plant: Mapping[str, str], pose_invalid: int) -> dict[str, Any]:
    """The run's `rig` record: the address, the bridge's view of the link (_RIG_KEYS) and
    C1's invalid axis samples."""
    rec: dict[str, Any] = {"address": address, "pose_invalid": pose_invalid}
    rec.update((k, plant[k]) for k in _RIG_KEYS if k in plant)
    rec["not_measured"] = list(NOT_MEASURED)
    return rec


def strict(value: Any) -> Any:
    """`value` with every non-finite float as None (the JSON's null: what the rig does not
    measure), recursively through dicts and lists."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [strict(v) for v in value]
    return value


def _count(kv: Mapping[str, str], key: str) -> int:
    try:
        return int(float(kv.get(key, "0") or 0))
    except ValueError:
        return 0
