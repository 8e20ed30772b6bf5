"""The runner's own view of a run of the graph (`msbs run`): an rclpy node that takes every
plant state (and estimate) in batches, the nodes' /diagnostics, and the readiness reports,
and computes the same metrics as `msbs sim` (msbs.analysis.metrics).

From a composed loop process the state and the estimate come in its loop trace
(msbs_graph.trace, a batch every 20 ms) rather than over their own topics at 2 kHz: once
the loop nodes' /diagnostics are matched the monitor waits (at most TRACE_WAIT_S) for a
batch if a trace writer is matched, reads what the trace carries from it and the rest
directly; a direct reader that took nothing yet gives its topic to the trace when a
batch names it."""

from __future__ import annotations

import math
import time
from typing import Any, cast

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from msbs import topics
from msbs.analysis import metrics
from msbs.loop.stability import spectral_radius
from msbs.params import number
from msbs_bringup.node_registry import MONITOR, NODES
from msbs_graph import wire
from msbs_graph.endpoints import Polled
from msbs_graph.qos import diagnostics_qos
from msbs_graph.readiness import Readiness, ReadinessBoard
from msbs_graph.trace import TraceReader
from msbs_interfaces.msg import DisturbanceEstimate, PlantState

__all__ = ["DIAG_DEPTH", "MONITOR", "TRACE_WAIT_S", "Monitor"]

DIAG_DEPTH = 200  # the monitor's /diagnostics reader queue (the writers keep 10)
# How long the monitor waits for a matched loop trace's first batch before it reads the
# state directly [s] (a batch goes out every 20 ms from the loop process's start).
TRACE_WAIT_S = 3.0


class Monitor:
    """The runner's own view of the run: every state (and estimate, when the metrics use
    it), taken in batches (a callback per message at 2 kHz would load the machine the loop
    runs on), and the nodes' /diagnostics, which give the CCD stream's counts and rates."""

    def __init__(
        self, context: Any, dt: float, estimates: bool, loop_nodes: int = len(NODES)
    ) -> None:
        self.node = rclpy.create_node(
            MONITOR, context=context, enable_rosout=False, start_parameter_services=False
        )
        self.passive = rclpy.create_node(
            "_msbs_run_monitor_inputs",
            context=context,
            enable_rosout=False,
            start_parameter_services=False,
        )
        self.dt = dt
        self.loop_nodes = loop_nodes  # the /diagnostics writers to match before the state
        self.x: dict[int, float] = {}
        self.f_d: dict[int, float] = {}
        self.u: dict[int, float] = {}
        self.in_gap = True
        self.left_gap_at: int | None = None  # the first step seen out of the gap
        self.f_hat: dict[int, float] = {}
        self.first_wall: float | None = None
        self.last_wall = 0.0
        self.last_step = -1
        self.diagnostics: dict[str, dict[str, str]] = {}
        # 2.5 s of samples at 2 kHz between two polls is more than the runner ever waits.
        self._qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=5000, reliability=ReliabilityPolicy.RELIABLE
        )
        self._wanted: list[tuple[Any, str, Any]] = [(PlantState, topics.STATE, self._state)]
        if estimates:
            self._wanted.append((DisturbanceEstimate, topics.ESTIMATE, self._estimate))
        self.inputs: list[tuple[Any, Any]] = []
        # The loop trace (msbs_graph.trace) and the topics read from it: topic -> (unpack,
        # handler). A reader with no writer costs nothing in a run of separate processes.
        self.trace = TraceReader(self.passive)
        self.traced: dict[str, tuple[Any, Any]] = {}
        self._trace_wait_from: float | None = None
        # A deeper reader queue than the writers' 10: every node's reports share this one
        # keyless topic, and a runner starved for a while must not let a burst of them
        # push a final report out of its queue.
        diag_qos = diagnostics_qos()
        diag_qos.depth = DIAG_DEPTH
        self.diag_sub = self.node.create_subscription(
            DiagnosticArray, topics.DIAGNOSTICS, self._diag, diag_qos
        )
        self.taken: dict[str, int] = {topic: 0 for _t, topic, _h in self._wanted}
        self.readiness = Readiness(self.node, self.readiness_counts)
        self.board = ReadinessBoard(self.node)

    def readiness_counts(self) -> dict[str, int]:
        """What the plant's start and lockstep pace wait on (msbs.topics): the
        topics this monitor reads, matched or not yet, and how many it has taken."""
        matched = {sub.topic: sub.get_publisher_count() for sub, _h in self.inputs}
        if self.traced:
            writers = self.trace.writers()
            matched.update((topic, writers) for topic in self.traced)
        out = {"in:" + t: matched.get(t, 0) for t in self.taken}
        out.update(("taken:" + t, n) for t, n in self.taken.items())
        return out

    def poll(self) -> None:
        """Take every state (and estimate) queued since the last poll."""
        self._poll_trace()
        if (
            not self.inputs
            and not self.traced
            and self.diag_sub.get_publisher_count() >= self.loop_nodes
        ):
            # Subscribe to the state only once every loop node's /diagnostics writer is
            # matched here: the plant starts when the state has its monitor subscriber, so
            # no node's report can be lost to discovery that completes late (on a loaded
            # machine the controller's endpoints were found seconds after the others').
            self._make_inputs()
        for sub, handle in self.inputs:
            n = 0
            while (m := sub.take()) is not None:
                handle(m)
                n += 1
            self.taken[sub.topic] += n

    def _make_inputs(self) -> None:
        """The state (and estimate) inputs: from the loop trace what it carries, directly
        the rest; nothing yet while a matched trace has sent no batch (TRACE_WAIT_S)."""
        trace = self.trace
        if not trace.heard() and trace.writers() > 0:
            now = time.monotonic()
            if self._trace_wait_from is None:
                self._trace_wait_from = now
            if now - self._trace_wait_from < TRACE_WAIT_S:
                return
        for t, topic, handle in self._wanted:
            if topic in trace.carried:
                self.traced[topic] = (wire.codec(t).unpack, handle)
            else:
                self.inputs.append((Polled(self.passive, t, topic, self._qos), handle))

    def _poll_trace(self) -> None:
        """Hand every traced message of the batches that arrived to its handler; a direct
        input that took nothing yet gives its topic to the trace once a batch names it."""
        # Publish times are on the system clock; the monitor's times are monotonic.
        offset = time.monotonic() - time.time()
        traced, taken = self.traced, self.taken
        for batch in self.trace.batches():
            names = batch.topics
            for i, stamp_ns, raw in batch.entries:
                got = traced.get(names[i])
                if got is not None:
                    got[1](got[0](raw), stamp_ns * 1e-9 + offset)
                    taken[names[i]] += 1
        for sub, handle in list(self.inputs):
            if sub.topic in self.trace.carried and not taken[sub.topic]:
                self.passive.destroy_subscription(sub.sub)
                self.inputs.remove((sub, handle))
                self.traced[sub.topic] = (wire.codec(sub.msg_type).unpack, handle)

    def close(self) -> None:
        """Destroy the monitor's nodes."""
        self.trace.close()
        self.passive.destroy_node()
        self.node.destroy_node()

    def _state(self, m: Any, when: float | None = None) -> None:
        """Keep state `m`, published at `when` (monotonic [s]; None: now)."""
        now = time.monotonic() if when is None else when
        if self.first_wall is None:
            self.first_wall = now
        self.last_wall = now
        self.x[m.step] = m.position
        self.f_d[m.step] = m.disturbance
        self.u[m.step] = m.voltage
        if not m.in_gap and (self.left_gap_at is None or m.step < self.left_gap_at):
            self.left_gap_at = int(m.step)
        self.in_gap = self.in_gap and m.in_gap
        self.last_step = max(self.last_step, m.step)

    def _estimate(self, m: Any, _when: float | None = None) -> None:
        self.f_hat[m.sample_index] = m.disturbance_estimate

    def _diag(self, m: Any) -> None:
        for st in m.status:
            self.diagnostics[st.name] = {kv.key: kv.value for kv in st.values}

    def summary(self, values: dict[str, object], last_step: int) -> dict[str, object]:
        """The shared metrics and the run's verdicts: `held_in_gap` (every state in the
        gap), `complete` (every step 0..last_step seen: a run stopped early is not),
        `small_signal_stable` (the settings' linearised loop); in real time also the share
        of commands that reached the plant in their period and the safe-output cycles."""
        # A rig steps on while the runner stops it: its run is steps 0..last_step.
        steps = sorted(k for k in self.x if k <= last_step)
        out = self._motion(values, steps, last_step)
        out.update(self._node_counts(steps))
        return out

    def _motion(
        self, values: dict[str, object], steps: list[int], last_step: int
    ) -> dict[str, object]:
        """The metrics of the states seen (steps), the verdicts and the run's timing."""
        t = [k * self.dt for k in steps]
        x = [self.x[k] for k in steps]
        f_d = [self.f_d[k] for k in steps]
        complete = bool(steps) and len(steps) == steps[-1] + 1 and steps[-1] >= last_step
        f_hat = None  # as SimResult.metrics: the estimate error only where it is used
        if values["compensation"] != "none":
            f_hat = [self.f_hat.get(k, math.nan) for k in steps]
        # No state follows the final period: its voltage is not seen here and the
        # effort holds the one before (a bag has the last command: msbs report is exact).
        voltage = metrics.applied_voltage(steps, [self.u[k] for k in steps])
        out = metrics.compute(
            t,
            x,
            cast(float, values["target"]),
            f_d,
            f_hat,
            voltage=voltage,
            u_max=number(values["u_max"], "u_max"),
            dt=self.dt,
        )
        out["small_signal_stable"] = spectral_radius(values) < 1.0
        wall = self.last_wall - self.first_wall if self.first_wall is not None else 0.0
        out.update(
            steps=len(steps),
            planned_steps=last_step + 1,
            complete=complete,
            held_in_gap=self.in_gap,
            left_gap_at_step=self.left_gap_at,
            x_min_m=min(x) if x else None,
            x_max_m=max(x) if x else None,
            sim_s=len(steps) * self.dt,
            wall_s=wall,
            steps_per_s=(len(steps) - 1) / wall if wall > 0 else None,
            # When the loop ran (CLOCK_MONOTONIC, as the state arrived here, within a
            # poll): bench/ counts each process's CPU per period in this window only.
            states_monotonic_s=[self.first_wall, self.last_wall]
            if self.first_wall is not None
            else None,
        )
        return out

    def _node_counts(self, steps: list[int]) -> dict[str, object]:
        """What the nodes' own reports say: the CCD stream, the commands in time, the
        safe-output cycles, and the states this monitor missed."""
        out: dict[str, object] = {}
        # The CCD stream, from the nodes' own counts: sent by the CCD (on a rig, by the
        # bridge), taken by the controller (its rate is the stream's arrival rate there).
        ccd = self._diag_of("ccd_sensor") or self._diag_of("plant")
        ctl = self._diag_of("controller")
        out.update(
            positions_sent=_num(ccd.get("sent:" + topics.POSITION)),
            positions_controlled=_num(ctl.get("cycles")),
            position_rate_hz=_num(ctl.get("mean_rate_hz")),
        )
        # Only from reports that cover the whole run: on a loaded machine a node's last
        # /diagnostics may not arrive, and an early report's counts would understate.
        plant = self._diag_of("plant")
        seen = steps[-1] if steps else 0
        stepped = _num(plant.get("step"))  # the plant's own count of steps taken
        late = _num(plant.get("late_commands"))
        in_time = None
        if stepped is not None and late is not None and steps and stepped >= seen:
            in_time = 100.0 * (stepped - late) / stepped
        out["commands_in_time_pct"] = in_time
        # The controller's count: includes the watchdog's 0 V after the plant stopped.
        final_ctl = _num(ctl.get("sample")) is not None and int(ctl["sample"]) >= seen - 1
        out["safe_output_cycles"] = _num(ctl.get("safe_cycles")) if final_ctl else None
        # The metrics above are the monitor's view: say so when it missed states (a real-
        # time runner starved of CPU), rather than report part of the run as all of it.
        sent = _num(plant.get("sent:" + topics.STATE))
        if isinstance(sent, int) and sent > len(steps):
            out["monitor_missed_states"] = sent - len(steps)
        return out

    def has_final_report(self, node: str) -> bool:
        """Whether the last report of `node` is its final one (sent as it stopped)."""
        return self._diag_of(node).get("final_report") == "true"

    def _diag_of(self, node: str) -> dict[str, str]:
        for name, kv in self.diagnostics.items():
            if name.rsplit("/", 1)[-1] == node:
                return kv
        return {}


def _num(text: str | None) -> float | int | None:
    if text is None:
        return None
    try:
        return int(text)
    except ValueError:
        return float(text)
