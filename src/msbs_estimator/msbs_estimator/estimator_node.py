"""disturbance_estimator (node `disturbance_estimator`): TD or LESO estimate of f_d.

Takes each CCD sample y(k) with the coil current I(k) of the same step and publishes the
estimate computed from sample k. Real time: triggered by the position sample, with the
current of that step if it is here (the current is one hop shorter, so it usually is;
the last few are kept), else the freshest. Lockstep: the positions and currents go
through a Sequencer (msbs_plant.lockstep): step k is computed once both of step k are
there, strictly in order, whatever order they arrive in; a repeated input sends the
cached estimate of its step again (a resend of the plant).
A change of any estimator parameter rebuilds the estimator, which re-primes on the next
sample (a short transient of f_d_hat).
"""

from __future__ import annotations

from typing import Any

from msbs_interfaces.msg import CoilCurrent, DisturbanceEstimate, PositionMeasurement
from msbs_plant import lockstep, wire
from msbs_plant.graph import CURRENT, ESTIMATE, GRAPH_PARAMS, OK, POSITION, WARN, LoopNode, \
    main_for, sequence_fields
from msbs_plant.params import ParamError, ParamTable
from msbs_plant.timing import LoopStats

from msbs_estimator.estimators import make_estimator
from msbs_estimator.params import ESTIMATOR_PARAMS

PACK_ESTIMATE = wire.codec(DisturbanceEstimate).pack
RING = 8  # steps of current samples kept for pairing with a later position


class EstimatorNode(LoopNode):
    TABLE = ParamTable.union(GRAPH_PARAMS, ESTIMATOR_PARAMS)
    FIXED = ("control_period",)

    def __init__(self, node_name: str = "disturbance_estimator", **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)
        self.est = make_estimator(self.values)
        self.raw = b""  # the last estimate as published
        self.y = 0.0
        self.y_ok = False
        self.y_k = -1
        # Current samples of the last RING steps, at step % RING: step, value, valid.
        self.cur_k = [-1] * RING
        self.cur_i = [0.0] * RING
        self.cur_ok = [False] * RING
        self.i_k = -1
        self.done_k = -1
        self.skipped = 0
        self.invalid = 0
        self.stats = LoopStats(float(self.values["control_period"]),  # type: ignore[arg-type]
                               deadlines=not self.lockstep)
        self._window = (0, 0)
        self.out = self.outlet(DisturbanceEstimate, ESTIMATE)
        self.seq: lockstep.Sequencer | None = None
        if self.lockstep:
            # lead 2: the controller needs f_hat(k) only at step k+1 (msbs_plant.lockstep).
            self.seq = self.sequenced({"position": (PositionMeasurement, POSITION, 0),
                                       "current": (CoilCurrent, CURRENT, 0)}, self.out, lead=2)
        else:
            # Real time: the current is taken when a position arrives (no dispatch).
            self.current_in = self.polled(CoilCurrent, CURRENT)
            self.position_in = self.inlet(PositionMeasurement, POSITION, self._on_position)

    # ---------------------------------------------------------------- lockstep
    def lockstep_step(self, k: int, inputs: dict[str, Any]) -> bytes:
        self._on_current(inputs["current"])
        self._take_position(inputs["position"])
        self._estimate()
        return self.raw

    def lockstep_restart(self, k: int) -> None:
        self.est = make_estimator(self.values)
        self.done_k = -1

    # ---------------------------------------------------------------- real time
    def _on_current(self, msg: Any) -> None:
        k = msg.sample_index
        j = k % RING
        self.cur_k[j] = k
        self.cur_i[j] = msg.current
        self.cur_ok[j] = msg.valid
        self.i_k = max(self.i_k, k)

    def _take_position(self, msg: Any) -> None:
        self.y = msg.position
        self.y_ok = msg.valid
        self.y_k = msg.sample_index
        self.stamp = (msg.stamp_sec, msg.stamp_nanosec)

    def _on_position(self, msg: Any) -> None:
        if msg.sample_index == self.done_k:  # the same sample again: repeat its estimate
            self.out.publish(self.raw)
            return
        self._take_position(msg)
        c = self.current_in.latest()  # type: ignore[attr-defined]
        if c is not None:
            self._on_current(c)
        self._estimate()

    def _estimate(self) -> None:
        k = self.y_k
        if self.done_k >= 0 and k > self.done_k + 1:
            self.skipped += k - self.done_k - 1
        self.done_k = k
        self.stats.cycle()
        j = k % RING
        if self.cur_k[j] != k:  # real time, current k not here (yet): the freshest one
            j = self.i_k % RING
        est = self.est
        f_hat = est.update(self.y, self.cur_i[j], self.y_ok and self.cur_ok[j])
        if not est.valid:
            self.invalid += 1
        self.raw = raw = PACK_ESTIMATE(*self.stamp, "", k, est.name, est.position,
                                       est.velocity, est.acceleration, est.em_force, f_hat,
                                       est.valid)
        self.out.publish(raw)

    def check_params(self, new: dict[str, object], changed: set[str]) -> str | None:
        if "calibration_file" in changed:  # a bad file is refused, never loaded mid-run
            try:
                make_estimator(new)
            except ParamError as exc:
                return str(exc)
        return None

    def apply_params(self, changed: set[str]) -> None:
        self.est = make_estimator(self.values)

    def report(self) -> tuple[bytes, str, dict[str, object]]:
        skipped, invalid = self._window
        self._window = (self.skipped, self.invalid)
        est = self.est
        fields: dict[str, object] = {
            "estimator": est.name, **self.stats.fields(), "sample": self.done_k,
            "skipped_samples": self.skipped,
            "invalid_inputs": self.invalid, "disturbance_estimate": est.disturbance,
            **sequence_fields(self.seq)}
        if self.skipped > skipped:
            return WARN, f"{self.skipped - skipped} samples skipped", fields
        if self.invalid > invalid:
            return WARN, f"{self.invalid - invalid} invalid inputs held the estimate", fields
        return OK, "estimating" if self.done_k >= 0 else "waiting for samples", fields


def main(args: list[str] | None = None) -> int:
    return main_for(EstimatorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
