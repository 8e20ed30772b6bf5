"""sixdof_pose_sensor (node `pose_sensor`): the visual sensor C1, one pose sample per plant
step (issue 24 stage 3; docs/model-6dof.md, Sections 10 and 15).

Samples each published SixDofPlantState's pose (x, y, z, pitch, yaw: the plant's own
floats, so C1 sees exactly the offline loop's pose) through msbs.sixdof.sensor.PoseSensor
(x: the CCD model, seeded sensor_seed; y, z, pitch, yaw: one generator seeded as channel
1) and publishes a PoseMeasurement with the per-axis validity, NaN where an axis dropped.
Event-driven on the plant's state, as ccd_sensor (docs/graph.md, Timing). Lockstep: the
states go through a Sequencer (msbs.loop.lockstep), so a resent state gives the cached
sample again and never draws the noise twice. Lockstep only so far (the 6-DOF plant is).
"""

from __future__ import annotations

from typing import Any

from msbs.params import PLANT_PARAMS, ParamError, ParamTable
from msbs.sixdof.sensor import POSE_SENSOR_PARAMS, PoseSensor, PoseSensorSettings
from msbs.topics import SIXDOF_POSE, SIXDOF_STATE
from msbs_graph import wire
from msbs_graph.loop_node import OK, WARN, LoopNode, sequence_fields
from msbs_graph.parameters import GRAPH_PARAMS
from msbs_graph.process import main_for
from msbs_interfaces.msg import PoseMeasurement, SixDofPlantState

_STATE_FIELDS = wire.codec(SixDofPlantState).fields
POSITION = _STATE_FIELDS.index("pose_position_x")
PITCH = _STATE_FIELDS.index("pitch")


class SixDofPoseNode(LoopNode):
    """The `pose_sensor` node: C1 on each plant step's pose (module docstring); publishes
    /msbs/sixdof/c1/pose."""

    TABLE = ParamTable.union(
        GRAPH_PARAMS, POSE_SENSOR_PARAMS, PLANT_PARAMS.subset(("control_period",))
    )
    FIXED = ("control_period",)

    def __init__(self, node_name: str = "pose_sensor", **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)
        if not self.lockstep:
            raise ParamError("lockstep=false: the 6-DOF graph runs in lockstep only so far")
        self.c1 = PoseSensor(PoseSensorSettings.from_values(self.values))
        self.raw = b""  # the last sample as published
        self.last_k = -1
        self.invalid = 0
        self._invalid_before = 0
        self.out = self.outlet(PoseMeasurement, SIXDOF_POSE)
        self.seq = self.sequenced({"state": (SixDofPlantState, SIXDOF_STATE, 0)}, self.out)

    def lockstep_step(self, k: int, inputs: dict[str, Any]) -> bytes:
        """Measurement k from plant state k."""
        s = inputs["state"]
        pose = (*s[POSITION : POSITION + 3], s[PITCH], s[PITCH + 1])
        y, ok = self.c1.sample(pose)
        if not all(ok):
            self.invalid += 1
        self.last_k = k
        # Stamped with the plant's step: the instant the pose held, which the sample measures.
        self.stamp = stamp = (s.stamp_sec, s.stamp_nanosec)
        self.raw = raw = self.out.send(*stamp, "", k, *y, *ok)
        return raw

    def lockstep_restart(self, k: int) -> None:
        """Start the sensor afresh at step k (a late joiner going back)."""
        self.c1 = PoseSensor(PoseSensorSettings.from_values(self.values))

    def apply_params(self, changed: set[str]) -> None:
        """A new C1 from the changed parameters (its noise sequences start again: C1 draws
        in blocks, so a change mid-run is a new sensor)."""
        self.c1 = PoseSensor(PoseSensorSettings.from_values(self.values))

    def report(self) -> tuple[bytes, str, dict[str, object]]:
        """The diagnostics of this window: the sample and the invalid ones."""
        before, self._invalid_before = self._invalid_before, self.invalid
        fields: dict[str, object] = {
            "sample": self.last_k,
            "invalid_samples": self.invalid,
            **sequence_fields(self.seq),
        }
        if self.invalid > before:
            return WARN, f"{self.invalid - before} samples with an invalid axis", fields
        return OK, "sampling" if self.last_k >= 0 else "waiting for the plant", fields


def main(args: list[str] | None = None) -> int:
    """Run the `sixdof_pose_sensor` executable (one node in its own process)."""
    return main_for(SixDofPoseNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
