"""Replay through the ROS nodes: the bag's CCD positions and coil currents published to a
`disturbance_estimator` and a `dfcf_controller` started as processes (as `msbs run` and
`ros2 run` start them), their estimates and commands collected by sample index.

Two paces:
- lockstep: the nodes run with lockstep:=true; sample k (current, then position) goes
  out once the command for sample k-1 is back, so the result is deterministic and equals
  the offline replay of the cores (msbs_report/replay.py) exactly;
- recorded: the nodes run in real time and the samples go out at the pace the recorder
  logged them (log time differences), so the controller takes whatever estimate and
  current are freshest, as on the rig. On a loaded machine the pace slips; the summary
  says by how much.

Stand-in for `ros2 bag play`, which is not in this venv (ros2cli is not on PyPI).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from msbs.plant.model import PlantSettings
from msbs_bringup.processes import NodeProcess, RunError, stop_all
from msbs_report.replay import CURRENT, POSITION, Recorded, Replayed
from msbs_report.report import COMMAND, ESTIMATE

if TYPE_CHECKING:  # rclpy is imported only when a replay runs
    from rclpy.context import Context

PACES = ("lockstep", "recorded")
DISCOVERY_TIMEOUT_S = 60.0
RESEND_S = 0.5  # lockstep: a sample without its command after this long goes out again,
# with the sample before it
STEP_TIMEOUT_S = 20.0


def _node_argv(values: Mapping[str, object], lockstep: bool) -> list[tuple[str, list[str]]]:
    from msbs_bringup.node_params import commands, node_parameters

    params = node_parameters(dict(values), {"lockstep": lockstep})
    return [
        (name, argv)
        for name, argv in commands(params)
        if name in ("disturbance_estimator", "controller")
    ]


def replay_nodes(
    rec: Recorded, values: Mapping[str, object], pace: str, logs: Path | None = None
) -> tuple[Replayed, dict[str, object]]:
    """Publish the recorded samples to the two nodes; their outputs by recorded step."""
    if pace not in PACES:
        raise ValueError(f"pace={pace!r} is unknown: allowed {', '.join(PACES)}")
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    from msbs_graph import middleware

    lockstep = pace == "lockstep"
    middleware.use_profile()  # before the nodes start: they inherit it
    procs = [
        NodeProcess(name, argv, None if logs is None else open(logs / f"{name}.log", "w"))
        for name, argv in _node_argv(values, lockstep)
    ]
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    player = _Player(context, rec, PlantSettings.from_values(values).control_period)
    info: dict[str, object] = {"pace": pace}
    try:
        for p in procs:
            p.start()
        player.await_graph(procs)
        player.spin_for(0.5)  # the nodes' own matches (estimator -> controller) settle
        t0 = time.monotonic()
        late = player.play_lockstep() if lockstep else player.play_recorded(t0)
        player.spin_for(1.0)  # the last estimates and commands
        wall = time.monotonic() - t0
        info.update(wall_s=wall, recorded_s=float(rec.log_time_s[-1] - rec.log_time_s[0]))
        if late:
            arr = np.asarray(late) * 1e3
            info.update(
                send_late_p50_ms=float(np.percentile(arr, 50)),
                send_late_p99_ms=float(np.percentile(arr, 99)),
                send_late_max_ms=float(arr.max()),
            )
    finally:
        stop_all(procs, 5.0, idle=player.spin_for)
        player.node.destroy_node()
        rclpy.try_shutdown(context=context)
    info["exit_codes"] = {p.name: p.returncode for p in procs}
    info.update(commands_received=len(player.commands), estimates_received=len(player.estimates))
    return player.replayed(values), info


class _Player:
    """The player's node: publishes the recorded samples (current, then position, as the
    plant sends them) and collects the estimates and commands by sample index."""

    def __init__(self, context: Context, rec: Recorded, dt: float) -> None:
        import rclpy

        import msbs_graph as graph
        from msbs_graph import wire
        from msbs_interfaces.msg import (
            CoilCommand,
            CoilCurrent,
            DisturbanceEstimate,
            PositionMeasurement,
        )

        self.rec, self.dt = rec, dt
        self.node = rclpy.create_node(
            "msbs_replay_player",
            context=context,
            enable_rosout=False,
            start_parameter_services=False,
        )
        self.commands: dict[int, tuple[float, float, int]] = {}
        self.estimates: dict[int, float] = {}
        # As the runner's monitor: inputs taken in batches, serialized, no callback each
        # (at 2 kHz the executor's dispatch would cost the player its pace).
        qos_in = graph.input_qos(lockstep=True)  # reliable and deep: nothing is missed here
        self.cmd_in = graph.Polled(self.node, CoilCommand, COMMAND, qos_in)
        self.est_in = graph.Polled(self.node, DisturbanceEstimate, ESTIMATE, qos_in)
        self.pos_pub = self.node.create_publisher(
            PositionMeasurement, POSITION, graph.publisher_qos()
        )
        self.cur_pub = self.node.create_publisher(CoilCurrent, CURRENT, graph.publisher_qos())
        self.pack_pos = wire.codec(PositionMeasurement).pack
        self.pack_cur = wire.codec(CoilCurrent).pack
        self.ks = [int(v) for v in rec.k]
        self.ys, self.y_oks = [float(v) for v in rec.y], [bool(v) for v in rec.y_ok]
        self.cs, self.c_oks = [float(v) for v in rec.current], [bool(v) for v in rec.i_ok]

    def send(self, j: int) -> None:
        """Publish sample j: the current first, then the position, as the plant does."""
        # Sample index j, not the recorded step: a bag that starts late or has a gap (a
        # recorder that subscribed late) would stall the lockstep controller, which waits
        # for the estimate of the step before; the offline replay runs them in a row too.
        sec, nsec = divmod(round(self.ks[j] * self.dt * 1e9), 1_000_000_000)
        self.cur_pub.publish(self.pack_cur(sec, nsec, "", j, self.cs[j], self.c_oks[j]))
        self.pos_pub.publish(self.pack_pos(sec, nsec, "", j, self.ys[j], self.y_oks[j]))

    def take(self) -> None:
        """Every command and estimate that arrived, the first of each sample index."""
        while (m := self.cmd_in.take()) is not None:
            self.commands.setdefault(
                int(m.sample_index), (m.voltage, m.current_reference, m.status)
            )
        while (m := self.est_in.take()) is not None:
            self.estimates.setdefault(int(m.sample_index), m.disturbance_estimate)

    def spin_for(self, seconds: float) -> None:
        """Take what arrives for `seconds` [s]."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.take()
            time.sleep(0.002)

    def await_graph(self, procs: list[NodeProcess]) -> None:
        """Wait until every endpoint of the little graph matched, before sample 0 (a
        lockstep estimate lost to late discovery would stall the controller)."""
        node = self.node
        deadline = time.monotonic() + DISCOVERY_TIMEOUT_S
        while not (
            node.count_subscribers(POSITION) >= 2
            and node.count_subscribers(CURRENT) >= 2
            and node.count_subscribers(ESTIMATE) >= 2
            and node.count_publishers(COMMAND) >= 1
            and self.pos_pub.get_subscription_count() >= 2
            and self.cur_pub.get_subscription_count() >= 2
        ):
            if time.monotonic() > deadline:
                raise RunError(
                    f"the estimator and controller did not appear within {DISCOVERY_TIMEOUT_S:g} s"
                )
            if dead := [p.name for p in procs if p.poll() is not None]:
                raise RunError(f"{', '.join(dead)} exited during start-up")
            self.spin_for(0.05)

    def play_lockstep(self) -> list[float]:
        """Sample j once the command for sample j-1 is back (none is late: [])."""
        for j in range(len(self.ks)):
            self.send(j)
            sent = step_start = time.monotonic()
            while j not in self.commands:
                time.sleep(0.0001)  # the nodes need the CPU more than this loop
                self.take()
                now = time.monotonic()
                if now - sent > RESEND_S:
                    # Samples j-1 and j, as the plant resends steps k-1 and k: command j
                    # needs estimate j-1 too, and an estimate lost to a late estimator ->
                    # controller match (the 0.5 s settle before sample 0 is no match
                    # check) is answered again only for a repeated sample j-1.
                    if j > 0:
                        self.send(j - 1)
                    self.send(j)
                    sent = now
                if now - step_start > STEP_TIMEOUT_S:
                    raise RunError(
                        f"no command for sample {j} (step {self.ks[j]}) within {STEP_TIMEOUT_S:g} s"
                    )
        return []

    def play_recorded(self, t0: float) -> list[float]:
        """The samples at the pace the recorder logged them, from `t0` (monotonic [s]);
        how late each went out [s]."""
        log_time_s = self.rec.log_time_s
        late = []
        for j in range(len(self.ks)):
            due = t0 + float(log_time_s[j] - log_time_s[0])
            if (left := due - time.monotonic()) > 0:
                time.sleep(left)
            late.append(time.monotonic() - due)
            self.send(j)
            if j % 20 == 0:
                self.take()
        return late

    def replayed(self, values: Mapping[str, object]) -> Replayed:
        """The outputs by sample: NaN (status -1) where none came back."""
        n = len(self.ks)
        u, i_ref, f = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
        status = np.full(n, -1, dtype=np.int64)
        for j in range(n):
            if j in self.commands:
                u[j], i_ref[j], status[j] = self.commands[j]
            if j in self.estimates:
                f[j] = self.estimates[j]
        return Replayed(dict(values), u, i_ref, f, status)
