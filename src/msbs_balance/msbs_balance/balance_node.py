"""balance (node `balance`): the measured aerodynamic force on /msbs/balance/wrench.

Takes every disturbance estimate in batches from a 100 Hz steady timer, runs them
through the balance core (msbs.balance.model: anti-alias FIR and decimation at
`output_rate`) and publishes each reading as geometry_msgs/WrenchStamped: force.x is the
axial aerodynamic force in N, positive along f_d (towards coil 0, the flow direction),
in frame `msbs_balance`; the other components are 0 (one axis). The stamp is the
instant the reading refers to: the estimate's stamp minus the FIR's delay. Lost
samples and invalid estimates up to `max_bridge` are bridged; readings whose filter span
holds a model out of the coil gap or a longer gap are withheld and counted (/diagnostics:
`readings` + `withheld_readings` is every output instant).

Not part of the loop: the plant never waits for it, and it takes as little of the
machine as it can: one 2 kHz input (RELIABLE in lockstep, BEST_EFFORT with a deep
history in real time, so the estimator's writer never serves its acknowledgements), the
controller's saturation from its 1 Hz /diagnostics, and a process niced below the
loop's (`niceness`) that ignores the run's `thread_priority` and `lock_memory`.
Quality (noise, saturation, in gap, valid, calibration) in /diagnostics at 1 Hz.
"""

from __future__ import annotations

import os

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from msbs.balance.model import Balance
from msbs.balance.params import BALANCE_PARAMS
from msbs.params import ParamError, ParamTable, Value
from msbs.topics import DIAGNOSTICS, ESTIMATE
from msbs_graph import wire
from msbs_graph.loop_node import OK, WARN, LoopNode
from msbs_graph.parameters import GRAPH_PARAMS
from msbs_graph.process import main_for
from msbs_graph.qos import READER_DEPTH, diagnostics_qos
from msbs_interfaces.msg import DisturbanceEstimate

WRENCH = "/msbs/balance/wrench"
FRAME = "msbs_balance"
PACK_WRENCH = wire.codec(WrenchStamped).pack
DRAIN_PERIOD_S = 0.01


def _every_message(lockstep: bool) -> QoSProfile:
    """A deep reader queue, so a batch never overflows; RELIABLE only in lockstep."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=READER_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if lockstep else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


class BalanceNode(LoopNode):
    """The `balance` node: the estimates in, one WrenchStamped per balance reading out, its
    quality in /diagnostics (the module docstring has the whole contract)."""

    TABLE = ParamTable.union(GRAPH_PARAMS, BALANCE_PARAMS)
    FIXED = ("control_period",)
    # Niceness is a process's: only a balance in a process of its own (its executable's
    # main) lowers it, never a process it shares with loop nodes (a test, a container),
    # where nice 10 slowed the whole in-process lockstep loop 16x on a loaded machine.
    OWN_PROCESS = False

    def __init__(self, node_name: str = "balance", **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)
        # The real-time settings of a run are the loop's: under SCHED_FIFO at the loop's
        # priority this process's 10 ms batches would delay a loop thread on its CPU, so
        # it keeps normal scheduling (niced) and leaves memory locking to the loop.
        self.rt_ignored = int(self.values["thread_priority"])
        self.values["thread_priority"] = 0
        self.values["lock_memory"] = False
        self.values["cpu_dma_latency"] = -1
        self.core = Balance(self.values)
        self._window = (0, 0, 0)
        self.ctl_saturated = 0  # the controller's saturated_cycles, from its diagnostics
        # Niced at its first batch, not here: niced while the run starts, its set-up came
        # last of all the processes' (0.6-0.9 s after the loop nodes') and the plant's
        # step 0 waits for its reader.
        self.nice_to: int | None = int(self.values["niceness"]) if self.OWN_PROCESS else None
        self.niced = os.nice(0)
        if self.rt_ignored and "thread_priority" in self.params.given:
            self.get_logger().info(
                f"thread_priority {self.rt_ignored} is the loop's: the balance runs with "
                f"normal scheduling at nice {max(self.nice_to or 0, self.niced)}"
            )
        self.out = self.outlet(WrenchStamped, WRENCH)
        self.estimates = self.polled(DisturbanceEstimate, ESTIMATE, _every_message(self.lockstep))
        self.create_subscription(
            DiagnosticArray, DIAGNOSTICS, self._on_diagnostics, diagnostics_qos()
        )
        self.timer = self.periodic(DRAIN_PERIOD_S, self._drain)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name.rsplit("/", 1)[-1] == "controller":
                for kv in st.values:
                    if kv.key == "saturated_cycles" and kv.value.isdigit():
                        self.ctl_saturated = int(kv.value)

    def _drain(self) -> None:
        if self.nice_to is not None:
            self.niced, self.nice_to = _nice(self.nice_to), None
        core = self.core
        delay_ns = round(core.delay_s * 1e9)
        period_ns = round(core.dt * 1e9)
        while (m := self.estimates.take()) is not None:
            k = m.sample_index
            self.stamp = (m.stamp_sec, m.stamp_nanosec)
            stamp_ns = m.stamp_sec * 1_000_000_000 + m.stamp_nanosec
            for r in core.push(
                k, m.disturbance_estimate, m.em_force_estimate, m.position_filtered, m.valid
            ):
                if not r.valid:
                    continue  # withheld: counted by the core, said in /diagnostics
                # The instant the reading refers to: its own sample's time (a reading of a
                # bridged gap ends before sample k) minus the FIR's delay.
                ns = stamp_ns - (k - r.sample) * period_ns - delay_ns
                sec, nsec = divmod(max(ns, 0), 1_000_000_000)
                self.out.publish(PACK_WRENCH(sec, nsec, FRAME, r.force, 0.0, 0.0, 0.0, 0.0, 0.0))

    def check_params(self, new: dict[str, Value], changed: set[str]) -> str | None:
        """The reason the balance core refuses the would-be values `new`, or None."""
        try:
            Balance(new)
        except ParamError as exc:
            return str(exc)
        return None

    def apply_params(self, changed: set[str]) -> None:
        """Rebuild the balance core from the accepted values; it re-primes on the next
        readings."""
        self.core = Balance(self.values)  # re-primes: the next span's readings only

    def report(self) -> tuple[bytes, str, dict[str, object]]:
        """The 1 Hz diagnostics: level, message and fields (method, rate, filter, readings,
        noise, saturation, calibration) of the window since the last report."""
        c = self.core
        withheld, sat, bad = self._window
        self._window = (c.withheld, self.ctl_saturated, c.bad_samples)
        noise = c.noise_std()
        cal = c.calibration
        fields: dict[str, object] = {
            "method": c.method,
            "output_rate_hz": float(self.values["output_rate"]),
            "bandwidth_3db_hz": c.filter.minus_3db_hz(),
            "delay_ms": c.delay_s * 1e3,
            "readings": c.outputs,
            "withheld_readings": c.withheld,
            "force_N": c.recent[-1] if c.recent else float("nan"),
            "noise_std_N": noise,
            "noise_pct_fs": 100.0 * noise / c.full_scale,
            "controller_saturated_cycles": self.ctl_saturated,
            "invalid_samples": c.bad_samples,
            "lost_samples": c.gap_samples,
            "unbridged_gaps": c.long_gaps,
            "dropped_samples": c.dropped,
            "in_gap": c.in_gap,
            "estimate_valid": c.valid,
            "calibration": self.values["calibration_file"] or "none (model g(x))",
            "in_calibrated_range": cal is None or c.calibration_ok,
            "niceness": self.niced,
        }
        if c.withheld > withheld:
            return (
                WARN,
                (
                    f"{c.withheld - withheld} readings withheld (invalid estimate, out "
                    "of gap or a gap too long to bridge)"
                ),
                fields,
            )
        if self.ctl_saturated > sat:
            return (
                WARN,
                (
                    f"coil voltage saturated in {self.ctl_saturated - sat} cycles: "
                    "readings rely on the model beyond its authority"
                ),
                fields,
            )
        if c.bad_samples > bad:
            return WARN, "invalid estimates", fields
        return OK, "measuring" if c.outputs else "waiting for estimates", fields

    def close(self) -> None:
        """Run the estimates still queued through the core, then close the node."""
        self._drain()
        super().close()


def _nice(target: int) -> int:
    """Lower this process's priority to `target` (never raise it); returns the value held."""
    now = os.nice(0)
    if target > now:
        now = os.nice(target - now)
    return now


def main(args: list[str] | None = None) -> int:
    """Run the balance node in a process of its own (niced to `niceness`); the exit code."""
    BalanceNode.OWN_PROCESS = True
    return main_for(BalanceNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
