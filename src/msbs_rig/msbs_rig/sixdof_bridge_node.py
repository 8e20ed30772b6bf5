"""sixdof_hardware_bridge (node `plant`): the ROS side of a 6-DOF rig, a drop-in for
sixdof_plant_sim + sixdof_pose_sensor (issue 24; docs/bridge.md, "The 6-DOF bridge").

It wraps `RigLink6` (link_dof6.py: protocol version 4, ten coils; the UDP socket,
validation, staleness, e-stop and clamping, all tested without ROS) and maps it onto the
6-DOF graph's topics (msbs.topics, SIXDOF_*), the same messages the simulated plant side
publishes, so the 6-DOF estimator and controller run unchanged:
- every accepted SAMPLE k -> /clock (lockstep only, t = k T_s), CoilCurrents k (the ten
  measured currents, NaN and valid=false when the rig flags them invalid), PoseMeasurement
  k (C1's x, y, z, pitch, yaw with the per-axis validity, NaN on an invalid axis: what
  sixdof_pose_sensor publishes) and SixDofPlantState k (for recorders: the measured pose,
  currents and the voltages the rig applied; what the rig does not measure, the twist,
  roll, wrenches and loads, is NaN). The bridge is the only publisher of the pose: no
  pose_sensor runs against a rig;
- every CoilCommands of the bound controller -> a COMMAND of its ten voltages answering
  its sample_index, through the plant side's coil guard as in sixdof_plant_sim: one
  `CoilGuard` over the ten voltages (msbs.runtime.coil_guard) fed by the graph's intake
  (msbs_graph.coil_intake.CoilIntake: the writer binding, non-finite voltages to 0 V,
  the refusal notes); RigLink6 clamps each coil to u_max and sends ten 0 V itself while
  the link is not OK or latched;
- the one latch (the link's, mirrored in the guard) on /msbs/sixdof/safety, `~/estop` and
  `~/rearm` (std_srvs/Trigger), diagnostics, the final report.

Everything else is the one-axis bridge's, shared through msbs_rig.rig_bridge_node
(RigBridge: the lifecycle transitions, the reader thread, the e-stop chain, the late
controller's hold and ramp in real time, the deactivate ramp, the lockstep start once the
loop is up; bridge_node.py's module docstring says how each behaves): what differs is the
coil count (ten voltages, held and ramped as one) and the codec (version 4).
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
import numpy.typing as npt
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from msbs.runtime.coil_guard import GUARD_PARAMS, CoilGuard, GuardSettings
from msbs.sixdof.pose import quat_from_angles
from msbs.topics import (
    CLOCK,
    SIXDOF_COMMAND,
    SIXDOF_CURRENT,
    SIXDOF_LOOP_LINKS,
    SIXDOF_POSE,
    SIXDOF_STATE,
)
from msbs_graph import wire
from msbs_graph.coil_intake import CoilIntake
from msbs_graph.loop_node import ERROR, OK, WARN
from msbs_graph.process import main_for
from msbs_graph.readiness import StartGate
from msbs_graph.safety import SIXDOF_SAFETY
from msbs_interfaces.msg import CoilCommands, CoilCurrents, PoseMeasurement, SixDofPlantState
from msbs_rig import protocol as rp
from msbs_rig import protocol_dof6 as p6
from msbs_rig.link import LinkConfig, LinkState
from msbs_rig.link_dof6 import DROP_REASONS, RigLink6, Sent6
from msbs_rig.rig_bridge_node import RigBridge

__all__ = ["SIXDOF_BRIDGE_LINKS", "SixDofBridgeNode", "main"]

COILS = p6.COILS
PACK_CURRENTS = wire.codec(CoilCurrents).pack
PACK_POSE = wire.codec(PoseMeasurement).pack
PACK_STATE = wire.codec(SixDofPlantState).pack
# Where the ten voltages sit in a CoilCommands record (its flat fields, msbs_graph.wire).
VOLTAGE = wire.codec(CoilCommands).fields.index("voltage_0")
_NAN3 = (math.nan,) * 3
# The loop the bridge waits for (lockstep) before it forwards sample 0: the currents and
# the pose go to the estimator and the controller; the bridge is the plant and C1, and
# nobody in the loop needs the plant state (the pose sensor is not run).
SIXDOF_BRIDGE_LINKS: tuple[tuple[str, str, str], ...] = tuple(
    (t, "plant" if w == "pose_sensor" else w, r)
    for t, w, r in SIXDOF_LOOP_LINKS
    if t != SIXDOF_STATE
)
LINK_PARAMS = ("sample_timeout", "hello_interval", "u_max", "max_batch")
CONFIGURE_LINK = ("bind_address", "bind_port", "rig_address", "rig_port", "key_file")


def _voltages(msg: Any) -> npt.NDArray[np.float64]:
    """A CoilCommands record's ten voltages (V), as the guard takes them."""
    return np.array(msg[VOLTAGE : VOLTAGE + COILS])


class RigIntake(CoilIntake[npt.NDArray[np.float64]]):
    """The graph's coil intake with the bridge's latch: the link's (which takes the rig's
    own reports) is the one that reaches the coils, so the services, the safety topic and
    a latch the guard sets (the controller's e-stop) go through the bridge."""

    def __init__(self, bridge: SixDofBridgeNode, guard: CoilGuard[npt.NDArray[np.float64]]) -> None:
        self.bridge = bridge
        super().__init__(
            bridge,
            guard,
            lambda: bridge.link.last_step if bridge._link is not None else 0,
            lambda: bridge.stamp,
            topic=SIXDOF_SAFETY,
            voltage_of=_voltages,
        )

    def latched(self) -> None:
        """The guard latched: the link latches too (ESTOP to the rig at once)."""
        bridge = self.bridge
        link = bridge._link
        if self.guard.estopped and bridge.configured and link is not None and not link.estopped:
            bridge._guard_latched()
            return
        super().latched()

    def publish(self) -> None:
        """The link's latch (with the rig's view) on /msbs/sixdof/safety; unconfigured,
        the guard's."""
        self.bridge._publish_latch(self.safety)

    def on_estop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """`~/estop`: the bridge's (the link's latch, then the guard's)."""
        return self.bridge._estop(request, response)

    def on_rearm(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """`~/rearm`: the bridge's (the link's refusals, then the guard's)."""
        return self.bridge._rearm(request, response)


class SixDofBridgeNode(RigBridge):
    """The `sixdof_hardware_bridge` node (`plant`): RigLink6 on the 6-DOF graph's topics,
    a managed (lifecycle) node (module doc; its lifecycle, reader and e-stop chain:
    RigBridge)."""

    COMMAND_TOPIC = SIXDOF_COMMAND
    # The cycle runs on the executor (RigBridge.HANDOFF): composed with the estimator and
    # the controller, every message goes in-process (msbs_graph.local_bus).
    HANDOFF = True

    def __init__(self, node_name: str = "plant", **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)
        v = self.values
        self.dt = float(v["control_period"])
        self.period_ns = round(self.dt * 1e9)
        self.lock = threading.RLock()
        self.running = not self.lockstep
        self._reset_counts()
        self.gate = StartGate(self, str(v["wait_for"]), SIXDOF_BRIDGE_LINKS)
        self.clock_msg = Clock()
        self.clock_out = self.outlet(Clock, CLOCK) if self.lockstep else None
        self.current_out = self.outlet(CoilCurrents, SIXDOF_CURRENT)
        self.pose_out = self.outlet(PoseMeasurement, SIXDOF_POSE)
        self.state_out = self.outlet(SixDofPlantState, SIXDOF_STATE)
        self.guard = CoilGuard(GuardSettings.from_values(v), np.zeros(COILS))
        self._init_lifecycle()
        self.command_in = self._command_inlet(CoilCommands)
        # The guard's intake: commands, the latch on /msbs/sixdof/safety, ~/estop, ~/rearm.
        self.intake = RigIntake(self, self.guard)
        self.safety = self.intake.safety
        if v["autostart"]:
            self._autostart()

    def _reset_counts(self) -> None:
        """The counts of one link (from its configure): forwarded + held = its samples."""
        self._reset_common()
        self._sent_u: tuple[float, ...] = (0.0,) * COILS
        self._link_was = LinkState.WAITING

    # ---------------------------------------------------------------- RigBridge's hooks
    def _open_link(self, cfg: LinkConfig, keys: rp.Keys) -> RigLink6:
        return RigLink6(cfg, keys)

    def _session_up(self, link: RigLink6) -> bool:
        c = link.counters
        return link.bound and link.rig_hello is not None and bool(c["samples"] or c["statuses"])

    def _link_rearm(self) -> bool:
        return self.link.rearm() == ""

    def _link_counts(self) -> dict[str, int]:
        return dict(self.link.counters)

    def _zero_out(self) -> str:
        link = self.link
        link.send_command(link.last_step, (0.0,) * COILS)
        return f"sent 0 V on all {COILS} coils for step {link.last_step}"

    def _no_rig(self, link: RigLink6) -> str:
        c = link.counters
        rig = f"{link.rig[0]}:{link.rig[1]}"
        if link.refusal:  # another protocol version or coil count: said by name
            return f"the rig at {rig} was refused: {link.refusal}"
        if c["bad_tag"]:
            return f"{c['bad_tag']} datagram(s) from the rig at {rig} failed authentication"
        if c["received"] == 0:
            host, port = link.address
            return f"nothing came from the rig at {rig} (does it send to {host}:{port}?)"
        drops = ", ".join(f"{r} {c[r]}" for r in DROP_REASONS if c[r])
        return f"the rig at {rig} answered but bound no session (dropped: {drops or 'none'})"

    def _link_state(self) -> LinkState:
        """The link's state; a change is said (RigLink6 has no callback)."""
        new = self.link.state()
        old, self._link_was = self._link_was, new
        if new is not old:
            self._on_link_state(old, new)
        return new

    def _send(self, step: int, u: Any) -> None:
        self._sent(self.link.send_command(step, tuple(np.broadcast_to(u, COILS).tolist())), step)

    def _sent(self, sent: Sent6, step: int) -> None:
        """Note what went out answering `step`."""
        if sent.reason == "nonfinite":
            self.note("nonfinite", True, "non-finite coil voltage commanded: sent 0 V", WARN)
        self.last_reason = sent.reason
        self._sent_ns = time.monotonic_ns()
        self._sent_u = sent.voltages
        self._sent_step = step

    # ---------------------------------------------------------------- samples out
    def _publish_sample(self, s: p6.Sample6, sec: int, nsec: int) -> None:
        """Sample k's ten currents and C1's pose (as sixdof_plant_sim and
        sixdof_pose_sensor publish them)."""
        k = s.step
        self.current_out.publish(
            PACK_CURRENTS(sec, nsec, "", k, *s.measured_currents, s.current_valid)
        )
        self.pose_out.publish(PACK_POSE(sec, nsec, "", k, *s.measured_pose, *s.valid))

    def _state_of(self, s: p6.Sample6, sec: int, nsec: int, in_gap: bool, limited: bool) -> bytes:
        """The SixDofPlantState of sample `s` (module docstring: what is NaN); the rig's
        one current-limited bit stands for each of the ten coils."""
        pose = s.measured_pose
        q = (
            quat_from_angles(pose[3], pose[4])
            if all(map(math.isfinite, pose[3:]))
            else [math.nan] * 4
        )
        return PACK_STATE(
            sec,
            nsec,
            "",
            s.step,
            *pose[:3],
            q[1],
            q[2],
            q[3],
            q[0],  # geometry_msgs/Quaternion is (x, y, z, w)
            *(math.nan,) * 6,  # the twist: not measured
            pose[3],
            pose[4],
            math.nan,  # roll: not measured
            *s.measured_currents,
            *s.voltages,
            *_NAN3,  # the coils' wrench and the loads: not measured
            *_NAN3,
            *_NAN3,
            *_NAN3,
            *(math.nan,) * 5,
            in_gap,
            *(limited,) * COILS,
        )

    def _publish_invalid(self, step: int, sec: int, nsec: int) -> None:
        """The ten currents and the pose of `step`, NaN and every one invalid."""
        self.current_out.publish(PACK_CURRENTS(sec, nsec, "", step, *(math.nan,) * COILS, False))
        self.pose_out.publish(PACK_POSE(sec, nsec, "", step, *(math.nan,) * 5, *(False,) * 5))

    # ---------------------------------------------------------------- commands in
    def _forward(self, msg: Any) -> None:
        """A command -> the intake (the guard) -> the rig (under the lock)."""
        link, g = self.link, self.guard
        self._sync_latch()
        step = msg.sample_index
        if step >= rp.NO_STEP:
            self.bad_commands += 1
            self.note("bad_command", True, f"command for step {step} is out of range: 0 V", WARN)
            self._send(link.last_step, g.off)
            return
        u = _voltages(msg)
        if not self.intake.offer(msg, u):
            self._check_publishers()  # name the node behind it, if discovery knows it
            return
        if self.lockstep:
            g.voltage(step)  # the guard's state of this step (fresh, or latched)
        elif link.estopped or g.state == "ramp":
            return  # held by the guard: the reader answers the samples (_cycle, _hold)
        self._send(step, u)

    # ---------------------------------------------------------------- lifecycle
    def _park_start(self) -> npt.NDArray[np.float64]:
        return np.array(self._sent_u)

    def _coils_text(self, u0: Any) -> str:
        return f"the {COILS} coils (at most {float(np.max(np.abs(u0))):.4g} V)"

    def apply_params(self, changed: set[str]) -> None:
        """Run-time changes: the link's limits and the guard's hold and ramp."""
        with self.lock:
            if changed & set(GUARD_PARAMS.names()):
                self.guard.configure(GuardSettings.from_values(self.values))
            if changed & set(LINK_PARAMS) and self.configured:
                link = self.link
                link.config = cfg = self._link_config()
                link.endpoint.hello_interval_ns = round(cfg.hello_interval * 1e9)
                hello = link.rig_hello
                link.rig_u_max = min(cfg.u_max, hello.u_max) if hello else cfg.u_max

    # ---------------------------------------------------------------- report
    def report(self) -> tuple[bytes, str, dict[str, object]]:
        """The 1 Hz diagnostics: the lifecycle, the link's counters and state, the guard."""
        with self.lock:
            link, g = self._link, self.guard
            self._sync_latch()
            self._check_publishers()
            fields: dict[str, object] = {
                **self._bridge_fields(),
                "dof": 6,
                "coils": COILS,
            }
            if link is not None:
                fields["state"] = link.state().value if self.configured else "closed"
                fields["rig"] = f"{link.rig[0]}:{link.rig[1]}"
                fields["session"] = "bound" if link.bound else "handshake"
                fields["u_max"] = f"{link.rig_u_max:g}"
                fields["refusal"] = link.refusal or "none"
                fields.update(link.counters)
                if link.last_sample is not None:
                    fields["last_step"] = link.last_sample.step
                    fields["rig_status"] = (
                        ",".join(rp.status_names(link.last_sample.status)) or "none"
                    )
            fields.update(g.fields())
            return (*self._level(), fields)

    def _level(self) -> tuple[bytes, str]:
        link, g = self._link, self.guard
        if self.last_transition_error:
            return ERROR, self.last_transition_error
        if g.estopped:
            return ERROR, f"e-stopped ({g.estop_reason}): 0 V on every coil until ~/rearm"
        if link is None or not self.configured:
            return WARN, f"{self.lifecycle_state}: no rig link (configure opens it)"
        if link.estopped:
            return ERROR, f"e-stopped ({link.estop_reason}): 0 V on every coil until ~/rearm"
        if link.refusal and not link.bound:  # another version or coil count: by name
            return ERROR, self._no_rig(link)
        last = link.last_sample
        if last is not None and last.status & rp.ST_OUT_OF_GAP:
            return ERROR, "the rod left the coil gap"
        if self.foreign:
            return ERROR, f"{self.foreign} (their commands are refused)"
        if g.refused_commands:
            return ERROR, f"refused {g.refused_commands} commands: {g.last_refusal}"
        state = link.state()
        if state is not LinkState.OK:
            return WARN, f"link {state.value}: commanding 0 V"
        if not self.active:
            return WARN, f"{self.lifecycle_state}: link ok, the coils not driven: activate to run"
        if not self.running:
            return WARN, "waiting for the 6-DOF loop"
        return OK, "link ok"


def main(args: list[str] | None = None) -> int:
    """Run `sixdof_hardware_bridge` in its own process; the exit code."""
    return main_for(SixDofBridgeNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
