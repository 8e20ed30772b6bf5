"""sixdof_balance (node `sixdof_balance`): the measured aerodynamic wrench of the 6-DOF rod
on /msbs/sixdof/balance/wrench (issue 24, item 4; docs/balance.md, "The 6-DOF balance").

Takes C1's pose (PoseMeasurement on /msbs/sixdof/c1/pose) and the ten measured coil
currents (CoilCurrents on /msbs/sixdof/coil/currents) in batches from a 100 Hz steady
timer, pairs them by sample index, runs each sample through the 6-DOF balance core
(msbs.sixdof.balance: F = m r'' - K_F I - m g, tau = J_t e x e'' + J_a s e' - K_tau I,
every term through the one-axis balance's linear-phase FIR, decimated to `output_rate`)
and publishes each reading as geometry_msgs/WrenchStamped: the wrench as it acts on the
rod, in the coils' world frame (docs/model-6dof.md Section 2: x from coil 0 towards coil
9, z up; frame `msbs_sixdof_balance`), the torque about the centre of mass. Its torque
has no component along the rod's axis: roll torque is not measurable (no coil exerts
it and C1 does not see roll). The stamp is the instant the reading refers to: the
sample's stamp minus the FIR's delay. A sample whose pose or currents never come is a
lost sample (bridged up to `max_bridge`, a longer gap withholds the readings whose span
holds it; /diagnostics: `readings` + `withheld_readings` is every output instant).

Not part of the loop: the plant never waits for it (it is not in SIXDOF_LOOP_LINKS) and,
as the one-axis balance, it keeps normal scheduling at nice `niceness` in a process of
its own. Quality in /diagnostics at 1 Hz: per axis `noise_<axis>` and `noise_<axis>_pct_fs`
(the one-axis figure on the residual after the load), the readings, lost, invalid and
dropped samples, `in_gap`, `sample_valid`, `roll_torque`: "not measured".
"""

from __future__ import annotations

from typing import Any

from geometry_msgs.msg import WrenchStamped

from msbs.params import ParamError, ParamTable, Value
from msbs.sixdof.balance import NAMED_AXES, SIXDOF_BALANCE_PARAMS, SixDofBalance
from msbs.topics import SIXDOF_BALANCE, SIXDOF_CURRENT, SIXDOF_POSE

# The one-axis balance's reader QoS (deep, RELIABLE only in lockstep) and its niceness.
from msbs_balance.balance_node import _every_message, _nice
from msbs_graph import wire
from msbs_graph.loop_node import OK, WARN, LoopNode
from msbs_graph.parameters import GRAPH_PARAMS
from msbs_graph.process import main_for
from msbs_interfaces.msg import CoilCurrents, PoseMeasurement

FRAME = "msbs_sixdof_balance"
PACK_WRENCH = wire.codec(WrenchStamped).pack
DRAIN_PERIOD_S = 0.01
# Where the arrays sit in the input records (their flat fields, msbs_graph.wire).
POSE = wire.codec(PoseMeasurement).fields.index("position_x")
POSE_VALID = wire.codec(PoseMeasurement).fields.index("valid_0")
CURRENT = wire.codec(CoilCurrents).fields.index("current_0")
# A sample held for its partner this many samples behind the newest: its partner is lost.
PAIR_WINDOW = 64


class SixDofBalanceNode(LoopNode):
    """The `sixdof_balance` node: poses and currents in, one WrenchStamped per reading out,
    its quality in /diagnostics (the module docstring has the whole contract)."""

    TABLE = ParamTable.union(GRAPH_PARAMS, SIXDOF_BALANCE_PARAMS)
    FIXED = ("control_period",)
    OWN_PROCESS = False  # niced only in a process of its own (see BalanceNode)

    def __init__(self, node_name: str = "sixdof_balance", **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)
        # The loop's real-time settings are not the balance's (as the one-axis balance).
        self.values["thread_priority"] = 0
        self.values["lock_memory"] = False
        self.values["cpu_dma_latency"] = -1
        self.core = SixDofBalance(self.values)
        self._withheld = 0
        self.nice_to: int | None = int(self.values["niceness"]) if self.OWN_PROCESS else None
        self.poses: dict[int, Any] = {}
        self.currents: dict[int, Any] = {}
        self.unpaired = 0  # samples whose pose or currents never came
        self.out = self.outlet(WrenchStamped, SIXDOF_BALANCE)
        qos = _every_message(self.lockstep)
        self.pose_in = self.polled(PoseMeasurement, SIXDOF_POSE, qos)
        self.current_in = self.polled(CoilCurrents, SIXDOF_CURRENT, qos)
        self.timer = self.periodic(DRAIN_PERIOD_S, self._drain)

    def _take(self) -> None:
        while (m := self.pose_in.take()) is not None:
            self.poses[m.sample_index] = m
        while (c := self.current_in.take()) is not None:
            self.currents[c.sample_index] = c

    def _drain(self) -> None:
        if self.nice_to is not None:
            _nice(self.nice_to)
            self.nice_to = None
        self._take()
        poses, currents = self.poses, self.currents
        newest = max(max(poses, default=-1), max(currents, default=-1))
        for k in sorted(poses.keys() & currents.keys()):
            self._push(k, poses.pop(k), currents.pop(k))
        # A sample waiting for a partner that fell far behind will not be completed.
        for waiting in (poses, currents):
            for k in [k for k in waiting if k < newest - PAIR_WINDOW]:
                del waiting[k]
                self.unpaired += 1

    def _push(self, k: int, pose: Any, current: Any) -> None:
        core = self.core
        delay_ns = round(core.delay_s * 1e9)
        period_ns = round(core.dt * 1e9)
        self.stamp = (pose.stamp_sec, pose.stamp_nanosec)
        stamp_ns = pose.stamp_sec * 1_000_000_000 + pose.stamp_nanosec
        readings = core.push(
            k,
            list(pose[POSE : POSE + 5]),
            list(pose[POSE_VALID : POSE_VALID + 5]),
            list(current[CURRENT : CURRENT + 10]),
            bool(current.valid),
        )
        for r in readings:
            if not r.valid:
                continue  # withheld: counted by the core, said in /diagnostics
            ns = stamp_ns - (k - r.sample) * period_ns - delay_ns
            sec, nsec = divmod(max(ns, 0), 1_000_000_000)
            self.out.publish(PACK_WRENCH(sec, nsec, FRAME, *r.force, *r.torque))

    def check_params(self, new: dict[str, Value], changed: set[str]) -> str | None:
        """The reason the balance core refuses the would-be values `new`, or None."""
        try:
            SixDofBalance(new)
        except ParamError as exc:
            return str(exc)
        return None

    def apply_params(self, changed: set[str]) -> None:
        """Rebuild the balance core (it re-primes on the next span of samples)."""
        self.core = SixDofBalance(self.values)

    def report(self) -> tuple[bytes, str, dict[str, object]]:
        """The 1 Hz diagnostics: per-axis noise, readings, lost and invalid samples."""
        c = self.core
        withheld, self._withheld = self._withheld, c.withheld
        fields: dict[str, object] = {
            "dof": 6,
            "output_rate_hz": float(self.values["output_rate"]),
            "bandwidth_3db_hz": c.filter.minus_3db_hz(),
            "delay_ms": c.delay_s * 1e3,
            "readings": c.outputs,
            "withheld_readings": c.withheld,
        }
        last = c.recent[-1] if c.recent else (float("nan"),) * 5
        for name, v, noise, fs in zip(NAMED_AXES, last, c.noise_std(), c.full_scale, strict=True):
            fields[f"{name}_reading"] = v
            fields[f"noise_{name}"] = noise
            fields[f"noise_{name}_pct_fs"] = 100.0 * noise / fs
        fields.update(
            roll_torque="not measured (no coil torques roll; C1 does not see it)",
            invalid_samples=c.bad_samples,
            lost_samples=c.gap_samples,
            unpaired_samples=self.unpaired,
            unbridged_gaps=c.long_gaps,
            dropped_samples=c.dropped,
            in_gap=c.in_gap,
            sample_valid=c.valid,
        )
        if c.withheld > withheld:
            return (
                WARN,
                f"{c.withheld - withheld} readings withheld (invalid pose or currents, out of "
                "gap, or a gap too long to bridge)",
                fields,
            )
        return OK, "measuring" if c.outputs else "waiting for poses and currents", fields

    def close(self) -> None:
        """Run the samples still queued through the core, then close the node."""
        self._drain()
        super().close()


def main(args: list[str] | None = None) -> int:
    """Run the 6-DOF balance node in a process of its own (niced to `niceness`)."""
    SixDofBalanceNode.OWN_PROCESS = True
    return main_for(SixDofBalanceNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
