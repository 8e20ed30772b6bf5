"""ccd_sensor (node `ccd_sensor`): the CCD line sensor, one sample per plant step.

The sensor is event-driven on the plant's state rather than on a second 2 kHz timer: two
free-running timers beat against each other (a sample is taken twice or skipped whenever
their phases cross, and the sensor-to-plant delay wanders over a whole period), while
sampling each published state gives exactly one measurement of x(k) per step k, the
offline simulator's timing, in real time and lockstep alike. Lockstep: the states go
through a Sequencer (msbs.loop.lockstep), so a resent or duplicated state gives the
cached sample again and never draws the noise twice.
"""

from __future__ import annotations

from typing import Any

from msbs.params import PLANT_PARAMS, ParamTable
from msbs.plant.sensors import CCD_PARAMS, CcdSensor, CcdSettings
from msbs.runtime.timing import LoopStats
from msbs.topics import POSITION, STATE
from msbs_graph import wire
from msbs_graph.loop_node import OK, WARN, LoopNode, sequence_fields
from msbs_graph.parameters import GRAPH_PARAMS
from msbs_graph.process import main_for
from msbs_interfaces.msg import PlantState, PositionMeasurement

PACK_POSITION = wire.codec(PositionMeasurement).pack


class CcdNode(LoopNode):
    """The `ccd_sensor` node: samples the true state with the CCD model (msbs.plant.sensors)
    and publishes /msbs/ccd/position for each plant step.
    """

    TABLE = ParamTable.union(GRAPH_PARAMS, CCD_PARAMS, PLANT_PARAMS.subset(("control_period",)))
    FIXED = ("control_period",)

    def __init__(self, node_name: str = "ccd_sensor", **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)
        self.ccd = CcdSensor(CcdSettings.from_values(self.values))
        self.raw = b""  # the last sample as published
        self.last_k = -1
        self.skipped = 0
        self.invalid = 0
        self.stats = LoopStats(float(self.values["control_period"]), deadlines=not self.lockstep)
        self._window = (0, 0)
        self.out = self.outlet(PositionMeasurement, POSITION)
        self.seq = None
        if self.lockstep:
            self.seq = self.sequenced({"state": (PlantState, STATE, 0)}, self.out)
        else:
            self.state_in = self.inlet(PlantState, STATE, self._on_state)

    def lockstep_step(self, k: int, inputs: dict[str, Any]) -> bytes:
        """Measurement k from plant state k (lockstep)."""
        self._on_state(inputs["state"])
        return self.raw

    def lockstep_restart(self, k: int) -> None:
        """Start the sensor afresh at step k (a late joiner going back)."""
        self.ccd = CcdSensor(CcdSettings.from_values(self.values))
        self.last_k = k - 1

    def _on_state(self, s: Any) -> None:
        k = s.step
        if k == self.last_k:  # a lockstep resend: repeat the sample, never re-draw it
            self.out.publish(self.raw)
            return
        if self.last_k >= 0 and k > self.last_k + 1:
            self.skipped += k - self.last_k - 1
        self.last_k = k
        self.stats.cycle()
        y, ok = self.ccd.sample(s.position)
        if not ok:
            self.invalid += 1
        # Stamped with the plant's tick: the instant x(k) held, which the sample measures.
        self.stamp = stamp = (s.stamp_sec, s.stamp_nanosec)
        self.raw = raw = PACK_POSITION(*stamp, "", k, y, ok)
        self.out.publish(raw)

    def apply_params(self, changed: set[str]) -> None:
        """Rebuild the sensor model from the changed parameters (between two cycles)."""
        ccd = CcdSensor(CcdSettings.from_values(self.values))
        if "sensor_seed" not in changed:
            ccd.rng = self.ccd.rng  # keep the noise sequence going
        ccd.pipe = self.ccd.pipe
        self.ccd = ccd

    def report(self) -> tuple[bytes, str, dict[str, object]]:
        """The diagnostics of this window: status, counts and latency."""
        skipped, invalid = self._window
        self._window = (self.skipped, self.invalid)
        fields: dict[str, object] = {
            **self.stats.fields(),
            "sample": self.last_k,
            "skipped_samples": self.skipped,
            "invalid_samples": self.invalid,
            **sequence_fields(self.seq),
        }
        if self.skipped > skipped:
            return WARN, f"{self.skipped - skipped} plant steps not sampled", fields
        if self.invalid > invalid:
            return WARN, f"{self.invalid - invalid} invalid samples", fields
        return OK, "sampling" if self.last_k >= 0 else "waiting for the plant", fields


def main(args: list[str] | None = None) -> int:
    """Run the `ccd_sensor` executable (one node in its own process)."""
    return main_for(CcdNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
