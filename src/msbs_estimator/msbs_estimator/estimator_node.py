"""disturbance_estimator (node `disturbance_estimator`): TD or LESO estimate of f_d.

Takes each CCD sample y(k) with the coil current I(k) of the same step and publishes the
estimate computed from sample k. Real time: triggered by the position sample, with the
current of that step if it is here (the current is one hop shorter, so it usually is;
the last few are kept), else the freshest. Lockstep: the positions and currents go
through a Sequencer (msbs.loop.lockstep): step k is computed once both of step k are
there, strictly in order, whatever order they arrive in; a repeated input sends the
cached estimate of its step again (a resend of the plant).
A change of any estimator parameter rebuilds the estimator, which re-primes on the next
sample (a short transient of f_d_hat).

Real time, the inputs are checked as in the controller: the sample index goes through
msbs.runtime.sample_index (a restart's backward jump is a resync: the estimator starts
afresh; a sample that came after a newer one, up to 10 ms behind it, is late: dropped,
counted; an index far ahead is dropped, counted; a duplicate repeats its estimate), and a
position whose freshest current is `stale_timeout` periods behind it (or ahead: another
run's) gives an invalid estimate (the estimator holds its state) instead of pairing the
two.

Plausibility (the core's checks, msbs.estimation.estimators): a position outside the gap
is an invalid input; an estimate beyond the force the coils can exert or changing
faster than `estimate_rate_limit` is refused and re-initialises the estimator; so does a
gap in valid samples longer than `estimate_max_gap` (real time, skipped sample indices
count towards it). Each is counted in the diagnostics (`out_of_range_positions`,
`implausible_forces`, `implausible_rates`, `estimator_reinits`, `settling_samples`),
named in `last_refusal` and logged once per event (WARN), and the estimate stays
invalid until the estimator has re-converged for `estimate_window`.
Parameters: the whole-loop check of msbs.loop.check with the values the
controller and plant report; a change that fails it is refused, start-up values that
fail it end the node (exit 2; docs/graph.md has the rule).
"""

from __future__ import annotations

from typing import Any

from msbs.estimation import estimators
from msbs.estimation.estimators import Estimator, EstimatorSettings, make_estimator
from msbs.estimation.params import ESTIMATOR_PARAMS
from msbs.loop import check as loop_check
from msbs.loop import lockstep
from msbs.params import LOOP_PARAMS, ParamError, ParamTable, Value
from msbs.runtime import sample_index
from msbs.runtime.timing import LoopStats
from msbs.topics import CURRENT, ESTIMATE, POSITION
from msbs_graph import wire
from msbs_graph.inputs import PositionSample, SampleGate
from msbs_graph.loop_guard import WholeLoopGuard
from msbs_graph.loop_node import ERROR, OK, WARN, LoopNode
from msbs_graph.parameters import GRAPH_PARAMS
from msbs_graph.process import main_for
from msbs_graph.sequencer import sequence_fields
from msbs_interfaces.msg import CoilCurrent, DisturbanceEstimate, PositionMeasurement

PACK_ESTIMATE = wire.codec(DisturbanceEstimate).pack
RING = 8  # steps of current samples kept for pairing with a later position
# The diagnostics' names of the estimator core's plausibility counts (Estimator.counts).
PLAUSIBILITY_FIELDS = {
    estimators.OUT_OF_RANGE: "out_of_range_positions",
    estimators.IMPLAUSIBLE_FORCE: "implausible_forces",
    estimators.IMPLAUSIBLE_RATE: "implausible_rates",
    "reinits": "estimator_reinits",
    estimators.SETTLING: "settling_samples",
}


class EstimatorNode(LoopNode):
    """The `disturbance_estimator` node: the TD estimator (or the LESO) of
    msbs.estimation.estimators on the graph.

    Takes /msbs/ccd/position and /msbs/coil/current of each sample and publishes
    /msbs/estimator/disturbance (f_d_hat, Eq. 24) for the same sample index.
    """

    TABLE = ParamTable.union(GRAPH_PARAMS, LOOP_PARAMS, ESTIMATOR_PARAMS)
    FIXED = ("control_period",)

    def __init__(self, node_name: str = "disturbance_estimator", **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)
        self.loop_guard = WholeLoopGuard(self, loop_check.ESTIMATOR)
        self.guard = self.loop_guard.guard
        self.stale = float(self.values["stale_timeout"])
        self.gate = SampleGate(
            self.note,
            float(self.values["control_period"]),
            resync="the estimator starts afresh",
            rejected="no estimate of it",
        )
        self.stale_currents = 0
        # Plausibility counts of the estimators replaced so far (a rebuild starts at 0).
        self.counts_before = dict.fromkeys(PLAUSIBILITY_FIELDS, 0)
        self.recovering = False  # an out-of-range or re-initialised state not yet over
        self.last_refusal = ""  # the last one, in words (the core's last_refusal)
        self.est: Estimator = make_estimator(EstimatorSettings.from_values(self.values))
        self.raw = b""  # the last estimate as published
        self.pos = PositionSample(self)
        # Current samples of the last RING steps, at step % RING: step, value, valid.
        self.cur_k = [-1] * RING
        self.cur_i = [0.0] * RING
        self.cur_ok = [False] * RING
        self.i_k = -1
        self.done_k = -1
        self.skipped = 0
        self.invalid = 0
        self.stats = LoopStats(float(self.values["control_period"]), deadlines=not self.lockstep)
        self._window = (0, 0, 0, 0)
        self.out = self.outlet(DisturbanceEstimate, ESTIMATE)
        self.seq: lockstep.Sequencer | None = None
        if self.lockstep:
            # lead 2: the controller needs f_hat(k) only at step k+1 (msbs.loop.lockstep).
            self.seq = self.sequenced(
                {
                    "position": (PositionMeasurement, POSITION, 0),
                    "current": (CoilCurrent, CURRENT, 0),
                },
                self.out,
                lead=2,
            )
        else:
            # Real time: the current is taken when a position arrives (no dispatch).
            self.current_in = self.polled(CoilCurrent, CURRENT)
            self.position_in = self.inlet(PositionMeasurement, POSITION, self._on_position)

    # ---------------------------------------------------------------- lockstep
    def lockstep_step(self, k: int, inputs: dict[str, Any]) -> bytes:
        """Estimate k from position k and current k (lockstep)."""
        self._on_current(inputs["current"])
        self.pos.take(inputs["position"])
        self._estimate()
        return self.raw

    def lockstep_restart(self, k: int) -> None:
        """Start the estimator afresh at step k (a late joiner going back)."""
        self._restart()

    def _restart(self) -> None:
        """The estimator starts afresh (a restart of the plant or rig, a late join in
        lockstep)."""
        self._rebuild()
        self.done_k = -1
        self.i_k = -1
        self.cur_k = [-1] * RING

    def _rebuild(self) -> None:
        """A new estimator from the current values; the old one's counts are kept."""
        for name, n in self.est.counts.items():
            if name in self.counts_before:
                self.counts_before[name] += n
        self.est = make_estimator(EstimatorSettings.from_values(self.values))

    def plausibility_counts(self) -> dict[str, int]:
        """The plausibility counts of this node's life, by diagnostics name."""
        now = self.est.counts
        return {
            field: self.counts_before[name] + now[name]
            for name, field in PLAUSIBILITY_FIELDS.items()
        }

    # ---------------------------------------------------------------- real time
    def _on_current(self, msg: Any) -> None:
        k = msg.sample_index
        j = k % RING
        self.cur_k[j] = k
        self.cur_i[j] = msg.current
        self.cur_ok[j] = msg.valid
        self.i_k = k  # the newest by arrival (one writer): a forged far index does not stick

    def _on_position(self, msg: Any) -> None:
        verdict = self.gate.offer(msg.sample_index, self.done_k)
        if verdict is sample_index.DUPLICATE:  # the same sample again: repeat its estimate
            self.out.publish(self.raw)
            return
        if verdict is sample_index.REJECT or verdict is sample_index.LATE:
            return  # not trusted, or after a newer one: no estimate of it
        if verdict is sample_index.RESYNC:
            self._restart()
        self.pos.take(msg)
        c = self.current_in.latest()
        if c is not None:
            self._on_current(c)
        self._estimate()

    def _estimate(self) -> None:
        pos = self.pos
        k = pos.k
        est = self.est
        if self.done_k >= 0 and k > self.done_k + 1:
            self.skipped += k - self.done_k - 1
            est.skip(k - self.done_k - 1)  # samples that never came: part of a sensor gap
        self.done_k = k
        self.stats.cycle()
        j = k % RING
        fresh = True
        if self.cur_k[j] != k:  # real time, current k not here (yet): the freshest one
            j = self.i_k % RING
            fresh = 0 <= k - self.i_k < self.stale  # else: no current of this step to pair
            if not fresh:
                self.stale_currents += 1
        f_hat = est.update(pos.y, self.cur_i[j], pos.ok, fresh and self.cur_ok[j])
        if not est.valid:
            self.invalid += 1
            if est.refusal != estimators.INVALID_INPUT:
                self._implausible(k)
        elif self.recovering:
            self.recovering = False
            self.note("plausibility", "ok", f"estimate valid again at sample {k}")
        self.raw = raw = PACK_ESTIMATE(
            *self.stamp,
            "",
            k,
            est.name,
            est.position,
            est.velocity,
            est.acceleration,
            est.em_force,
            f_hat,
            est.valid,
        )
        self.out.publish(raw)

    def _implausible(self, k: int) -> None:
        """Log an out-of-range position (once per episode), a refused estimate or a
        re-initialisation (each) under the note key `plausibility`; the episode ends when
        the estimate is valid again (re-converged for `estimate_window`)."""
        est = self.est
        why = est.refusal
        if why == estimators.SETTLING and self.recovering:
            return  # re-converging: named when it began
        self.recovering = True
        self.last_refusal = est.last_refusal
        if why == estimators.OUT_OF_RANGE:
            value: object = why
            text = f"sample {k}: {est.last_refusal}; the estimate is invalid, its state held"
        else:
            value = ("reinit", self.plausibility_counts()["estimator_reinits"])
            window = est.window * float(self.values["control_period"])
            text = (
                f"sample {k}: {est.last_refusal}; the estimate is invalid for {window:g} s "
                "while it re-converges"
            )
        self.note("plausibility", value, text, WARN)

    def check_params(self, new: dict[str, Value], changed: set[str]) -> str | None:
        """A calibration file that does not load, then the whole-loop check on the
        would-be values with the controller's and plant's last reported values (nothing
        to judge until the controller has reported)."""
        if "calibration_file" in changed:  # a bad file is refused, never loaded mid-run
            try:
                make_estimator(EstimatorSettings.from_values(new))
            except ParamError as exc:
                return str(exc)
        return self.loop_guard.check(new, changed)

    def apply_params(self, changed: set[str]) -> None:
        """Rebuild the estimator from the changed parameters (between two cycles)."""
        self.loop_guard.applied(self.values)
        if "stale_timeout" in changed:
            self.stale = float(self.values["stale_timeout"])
        self._rebuild()

    def report(self) -> tuple[bytes, str, dict[str, object]]:
        """The diagnostics of this window: status, counts and latency."""
        skipped, invalid, reinits, out_of_range = self._window
        plaus = self.plausibility_counts()
        self._window = (
            self.skipped,
            self.invalid,
            plaus["estimator_reinits"],
            plaus["out_of_range_positions"],
        )
        est = self.est
        fields: dict[str, object] = {
            "estimator": est.name,
            **self.stats.fields(),
            "sample": self.done_k,
            "skipped_samples": self.skipped,
            "invalid_inputs": self.invalid,
            "disturbance_estimate": est.disturbance,
            "stale_currents": self.stale_currents,
            "index_resyncs": self.gate.counts["resyncs"],
            "invalid_indices": self.gate.counts["rejected"],
            "duplicate_samples": self.gate.counts["duplicates"],
            "late_samples": self.gate.counts["late"],
            **self.loop_guard.fields(),
            **plaus,
            "last_refusal": self.last_refusal,
            "force_bound": est.force_bound,
            **sequence_fields(self.seq),
        }
        if (failure := self.loop_guard.failure()) is not None:
            return ERROR, failure, fields
        if plaus["estimator_reinits"] > reinits:
            n = plaus["estimator_reinits"] - reinits
            return WARN, f"{n} re-initialisations (last: {self.last_refusal})", fields
        if plaus["out_of_range_positions"] > out_of_range:
            n = plaus["out_of_range_positions"] - out_of_range
            return WARN, f"{n} positions outside the gap held the estimate", fields
        if self.skipped > skipped:
            return WARN, f"{self.skipped - skipped} samples skipped", fields
        if self.invalid > invalid:
            return WARN, f"{self.invalid - invalid} invalid inputs held the estimate", fields
        return OK, "estimating" if self.done_k >= 0 else "waiting for samples", fields


def main(args: list[str] | None = None) -> int:
    """Run the `disturbance_estimator` executable (one node in its own process)."""
    return main_for(EstimatorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
