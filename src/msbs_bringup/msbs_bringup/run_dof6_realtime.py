"""`msbs run --dof 6` without --lockstep: the 6-DOF graph in real time, the plant's 2 kHz tick
pacing it (docs/model-6dof.md Section 17), judged by what the plant side did.

The four nodes are `msbs run --dof 6 --lockstep`'s (msbs_bringup.run_dof6: the same
registry rows, values and monitor), with three differences. The processes are those of
`--compose` (node_registry.SIXDOF_LAYOUTS, the one-axis meaning): `all`, the default, the
four nodes in one `loop_container` (members sixdof_plant_sim, sixdof_pose_sensor,
sixdof_estimator, sixdof_controller: msbs_bringup.container), handing their messages over
in-process (msbs_graph.local_bus) and their loop topics to the runner's monitor in the
loop trace's 20 ms batches (msbs_graph.trace), so nothing goes to another process per step;
`pairs` the plant side (plant + C1) and the control side (estimator + controller), one
process hop per direction; `none` one process per node. A value the nodes of one process
differ in goes to each by name (`-p plant:lockstep:=false`: process_commands). The plant
runs in real time (`lockstep:=false`: its own tick at 1/T_s, every command polled and
offered to its coil guard, msbs.runtime.coil_guard over the ten coils), while C1, the
estimator and the controller stay data-driven (`lockstep:=true`: each computes step k
once its inputs of step k are in, through its Sequencer, so the plant's tick paces them
and a late step is skipped, never waited for); and the scheduling is a real-time run's
(msbs_bringup.run_defaults: thread_priority 80 and cpu_dma_latency 0 where the machine
permits them, the runner's monitor under SCHED_FIFO below the loop; C1, the estimator and
the controller each a step below the node that feeds them; a composed process takes the
highest of its nodes').

Measured (bench/bench_sixdof_realtime.py, 2026-12-24 04:00 UTC, 2 vCPUs shared, load 4-5):
the default at 2 kHz held the rod in 3 of 3 8 s runs with no late command (loop latency
p50 260-320 us, p99 450-500 us), but the plant ran at 1821-1926 Hz, skipping 6.8 % of its
periods: the step's work in the one thread is 414-477 us of CPU per 500 us period (the
floor of the same minutes: 0.050 % of wakes > 250 us late, p99 44 us). `pairs` at 2 kHz
put the control process at 98 % of a CPU and lost the rod; `none` needs ~2.7 CPUs and holds
1 kHz only (docs/model-6dof.md Section 17).

The run ends when the monitor has seen the plant's last state (`--duration`); when a node
other than the plant exits first (killed, crashed), the run goes on while the plant lands
the model (its watchdog holds the last command for `command_hold`, ramps every coil to
0 V over `safe_ramp` and latches: the monitor sees the latch on /msbs/sixdof/safety) and
ends LANDED_TAIL_S after the latch, or at its last step. The plant exiting first fails
the run (exit 1), as a graph that makes no step for the timeout does.

`--bag DIR` records the run as the lockstep run is recorded (msbs_bringup.record_dof6: the
`recorder` node on the five loop topics and /diagnostics, started first, named in the
plant's `wait_for`, stopped last, the bag stamped with the run's settings, mode "real
time"), on the system clock; composed, the recorder reads the loop topics in the same loop
trace as the monitor (msbs_bringup.recorder_node). The bag is counted against what the
nodes sent (their final `sent:<topic>`): a topic it lacks messages of is named, with how
many, and the run exits 1 (or the verdict's 3); the counts are in `graph.bag` (`sent`:
per topic sent, recorded, lacking) and the recorder's CPU in `cpu_percent`. `msbs report`
and `msbs replay` read it as the runner judged the run (msbs_report.report_dof6). Not with
--rig (refused: the bridge traces nothing yet).

`--write-params FILE` and `--params-file FILE` are the lockstep run's (run_dof6.case and
run_dof6.write_params, msbs_bringup.params_file), with the real-time run's own values: the
plant's `lockstep` false (node_owned: a file may repeat it, not contradict it, and the
others' true), `executor` from --executor, `duration` (or, with --rig, `rig_address` and
`rig_port`, against the rig graph's tables: the bridge as node plant, no pose_sensor, whose
section is refused naming it). The layout and scheduling are chosen after the file
(run_cmd.choose_defaults, as the one-axis real-time run chooses them): a `thread_priority`
or `cpu_dma_latency` the file gives is given, as with --set (every node takes the file's
value, per node where its sections differ, `-p node:name:=value` in a composed process),
the runner picks only what neither gives (the priority then down the chain:
_below_the_plant); a written file has those left to the runner as comments saying what it
picks. A file read back starts the processes its --set values start, argument for argument
(tests/graph/test_run_dof6_realtime_params.py).

`--respawn` starts a node process other than the plant's that exits mid-run (killed,
crashed; not one refusing its parameters) again, as the lockstep run does
(run_graph._respawn, a fresh DDS participant id each time); the layout is then `pairs`
unless --compose says `none` (`all` is refused: the one process is the plant's). The plant
does not wait for it: its command watchdog lands the model meanwhile (held, ramped, 0 V
latched), and the restarted controller comes up following that latch (e-stopped until
/plant/rearm), so the run goes on to its end and exits 3 naming the e-stop; `graph` says
`restarts` and `rejoined_at_step` (where each restarted node's Sequencer joined). On this
2-vCPU machine pairs holds the rod at 1 kHz, not at 2 (docs/model-6dof.md Section 17).

`--live [PORT]` adds the live view (run_dof6._live: its own process at normal scheduling,
never in `wait_for`); composed, it takes the loop topics from the same loop trace's
batches (msbs_bringup.live_feed), so a Foxglove client watching every channel makes the
loop process send nothing more per step; its CPU is in `graph.cpu_percent.live_view`.

The JSON or table is `msbs sim --dof 6`'s of the recorded series (a step a topic missed at
the monitor repeats the one before it; the coil voltages are the ones the plant applied,
from its states), plus `graph`: the steps, the wall time and the rate (steps per second of
wall time, the runner's and the plant's own), the late commands and their share, the loop
latency (state k published -> command k at the plant), the plant's deadline misses, tick
jitter and process CPU per step, the layout (`compose`, `processes`), the topics the
monitor read in the loop trace and what it lost, the plant's coil guard as its final
report gives it (`plant_guard`: safe steps, watchdog trips, the latch and its reason, the
refused writers by name and `refused_unseen`, their commands that never arrived), the
controller's refusals as its final report gives them (`controller`: its safe outputs, unmet
demands, `compensation_refusals`, `out_of_range_positions` and `last_refusal`), the CPU
of each node process (and the runner) from step 0 to the end as a share of one CPU, the
steps each topic missed at the monitor, the exit codes;
and `verdict`, msbs_report.verdict.judge over the nodes' final diagnostics: exit 3 with
the failures named when the plant latched its e-stop, applied its safe policy, the rod left the
working volume (or the loop lost it, `lost`), a node was lost, or more than
`--late-limit` % of the commands were late; 0 when held.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

import msbs_bag as bag
from msbs.params import ParamError, Value
from msbs.runtime import realtime
from msbs.topics import SIXDOF_LOOP_LINKS, SIXDOF_POSE, SIXDOF_STATE
from msbs_bringup import container, domain, rig_dof6, run_defaults, sim_dof6
from msbs_bringup.node_registry import (
    MONITOR,
    SIXDOF_NODES,
    Row,
    member,
    sixdof_layout,
    sixdof_nodes,
)
from msbs_bringup.processes import NodeProcess, RunError, executable, report_hung, stop_all
from msbs_bringup.record_dof6 import RECORDER, Recording, full_parameters
from msbs_bringup.run_cmd import choose_defaults, rig_address
from msbs_bringup.run_dof6 import (
    EXIT_NODE_FAILED,
    _failed,
    _live,
    _Monitor,
    _node_errors,
    _num,
    _restarted,
    _result,
    _series,
    _session,
    _teardown_exit_codes,
    case,
    commands,
    node_values,
    write_params,
)
from msbs_bringup.run_graph import _respawn
from msbs_graph.parameters import ros_value
from msbs_report.verdict import (
    EXIT_FAILED,
    EXIT_OK,
    EXIT_REFUSED,
    VERDICT_PARAMS,
    failure_text,
    judge,
    verdict_record,
)

__all__ = ["LANDED_TAIL_S", "run"]

# After the plant latched with a node lost: this much longer [s], so the states show the
# coils at 0 V and the plant's next report says what it did.
LANDED_TAIL_S = 1.2
# --write-params: how the priority the runner picks is given out (_below_the_plant).
_BELOW_NOTE = " for the plant, 1 below for C1, 2 for the estimator and the controller"
CHECK_S = 0.02  # the runner checks the processes and the steps this often [s]
FINAL_REPORTS_S = 3.0
# The plant's coil guard as its final report gives it (msbs.runtime.coil_guard.fields).
_GUARD_KEYS = (
    "coil",
    "estopped",
    "estop_reason",
    "degraded_steps",
    "safe_steps",
    "safe_output_steps",
    "watchdog_trips",
    "held_commands",
    "refused_commands",
    "refused_writers",
    "refused_unseen",
    "bound_writer",
)
# What the controller refused or could not do, as its final report gives it
# (msbs.sixdof.controller's counts and sixdof_controller's).
_CONTROLLER_KEYS = (
    "estopped",
    "safe_outputs",
    "unmet_demands",
    "compensation_refusals",
    "out_of_range_positions",
    "last_refusal",
)


def _refuse(args: argparse.Namespace) -> None:
    """ParamError naming what the real-time 6-DOF run does not take (beyond run_dof6's)."""
    if getattr(args, "bag", None) and getattr(args, "rig", None):
        raise ParamError(
            "--bag with --dof 6 --rig is not offered yet (simulated real-time runs are recorded)"
        )
    try:
        VERDICT_PARAMS["late_commands_limit"].check(args.late_limit)
    except ParamError:
        raise ParamError(
            f"--late-limit {args.late_limit:g}: must be a share of the commands, 0-100 %"
        ) from None


def run(args: argparse.Namespace) -> int:
    """Run the 6-DOF graph in real time (module docstring); the exit code."""
    _refuse(args)
    rig = bool(getattr(args, "rig", None))
    bag_wanted = bool(getattr(args, "bag", None))
    owned: dict[str, object] = {"lockstep": True, "executor": args.executor}
    if rig:  # the rig steps for as long as it runs; the runner stops after --duration
        owned["rig_address"], owned["rig_port"] = rig_address(args.rig)
    else:
        owned["duration"] = float(args.duration)
    # The plant's tick paces the graph; the rest follow (lockstep: data-driven).
    c = case(args, owned, rig, node_owned={"plant": {"lockstep": False}})
    if args.write_params:
        mode = f"real time, rig {args.rig}" if rig else "real time"
        return write_params(args, c, mode, {"thread_priority": _BELOW_NOTE})
    values, extra = c.values, c.extra
    # The layout and scheduling: what --set or the file gives, the rest the runner's.
    choice = choose_defaults(args, c.from_file)
    extra.update(choice.settings, wait_for=MONITOR + (f",{RECORDER}" if bag_wanted else ""))
    keep = c.keep | set(choice.settings) | {"wait_for"}
    params = node_values(values, extra, c.tables, c.model, c.per_node, keep)
    _below_the_plant(params, choice.settings)
    groups = sixdof_layout(choice.compose, rig)
    recording = None
    try:
        cmds = process_commands(params, groups, sixdof_nodes(rig)) + _live(args)
        if bag_wanted:  # the nodes' every parameter, as they ran (the bag says them)
            full = full_parameters(values, extra, c.tables)
            for name, p in params.items():
                full[name].update(p)
            recording = Recording(args, values, full)
    except RunError as exc:
        print(f"msbs run: {exc}", file=sys.stderr)
        return EXIT_REFUSED
    if args.dry_run:
        for _name, argv in ([("recorder", recording.argv)] if recording else []) + cmds:
            print(" ".join(argv))
        return EXIT_OK
    print(choice.line, file=sys.stderr)
    dds = domain.claim()
    dds.apply()
    print(f"msbs run: DDS domain {dds.describe()}", file=sys.stderr)
    with dds:
        traced = _traced(groups, os.environ, rig)
        return _run_graph(args, values, cmds, choice, traced, recording)


def _below_the_plant(params: dict[str, dict[str, Value]], chosen: dict[str, int]) -> None:
    """A chosen SCHED_FIFO priority P, down the chain the plant's tick starts: the plant P,
    C1 P - 1, the estimator and the controller P - 2, so that a node never delays the one
    that feeds it (SCHED_FIFO does not preempt among equals). All at P, 1 kHz: the
    controller took 2905 of its inputs stale and the watchdog landed the model at step
    570; ordered: none stale, 4.8 % of the commands late, held."""
    priority = chosen.get("thread_priority", 0)
    below = {"pose_sensor": 1, "disturbance_estimator": 2, "controller": 2}
    if priority > max(below.values()):
        for name, drop in below.items():
            if name in params:  # no pose_sensor on a rig
                params[name]["thread_priority"] = priority - drop


def process_commands(
    params: dict[str, dict[str, Value]],
    groups: tuple[tuple[str, ...], ...],
    rows: tuple[Row, ...] = SIXDOF_NODES,
) -> list[tuple[str, list[str]]]:
    """(process, argv) of each process of the layout `groups` (node names): a node alone
    as `ros2 run` starts it (run_dof6.commands), several as `loop_container --nodes`
    (msbs_bringup.container; the process named `a+b`). A value every member of a group
    has alike is `-p name:=value`; one they differ in (the plant's `lockstep`, the
    priorities of _below_the_plant) goes to each node by name, `-p node:name:=value`."""
    alone = dict(commands(params, rows))
    by_name = {row[2]: row for row in rows}
    out = []
    for group in groups:
        if len(group) == 1:
            out.append((group[0], alone[group[0]]))
            continue
        argv = [
            str(executable("msbs_bringup", "loop_container")),
            "--nodes",
            ",".join(member(by_name[n]) for n in group),
            "--ros-args",
        ]
        keys = dict.fromkeys(k for n in group for k in params[n])
        for k in keys:
            got = [params[n].get(k) for n in group]
            if all(k in params[n] for n in group) and all(v == got[0] for v in got):
                argv += ["-p", f"{k}:={ros_value(params[group[0]][k])}"]
                continue
            argv += [
                a
                for n in group
                if k in params[n]
                for a in ("-p", f"{n}:{k}:={ros_value(params[n][k])}")
            ]
        out.append(("+".join(group), argv))
    return out


def _traced(
    groups: tuple[tuple[str, ...], ...], environ: Mapping[str, str], rig: bool = False
) -> tuple[str, ...]:
    """The monitor's topics that come in a loop trace (msbs_graph.trace): those whose
    writer is composed with other nodes in a process that hands its messages over
    in-process and traces them (container.local_delivery, container.loop_trace). On a
    `rig` the 6-DOF bridge, node `plant`, writes C1's pose too; it publishes from the spin
    loop (rig_bridge_node.RigBridge.HANDOFF), so its process traces like the plant's.
    Read over DDS instead, the runner took 41 % of a CPU at 1 kHz and the rod was lost."""
    writer = {topic: node for topic, node, _reader in SIXDOF_LOOP_LINKS}
    if rig:
        writer[SIXDOF_POSE] = "plant"
    composed = {
        n
        for g in groups
        if container.local_delivery(list(g), environ) and container.loop_trace(environ)
        for n in g
    }
    return tuple(t for t in _Monitor.TOPICS if writer[t] in composed)


class _TracedMonitor(_Monitor):
    """run_dof6's monitor, reading the topics `traced` in the loop trace's batches (one
    wake-up per 20 ms per composed process, not 2 kHz per topic: the loop process's DDS
    sends nothing to it per step) and the rest over DDS; `poll` takes the batches."""

    def __init__(self, context: Any, traced: tuple[str, ...]) -> None:
        from rclpy.node import Node

        from msbs_graph.trace import TraceReader

        super().__init__(context, tuple(t for t in self.TOPICS if t not in traced))
        # On a node no executor spins: the trace is taken by poll, never dispatched.
        self.passive = Node(
            "_msbs_run_monitor_inputs",
            context=context,
            enable_rosout=False,
            start_parameter_services=False,
        )
        self.trace = TraceReader(self.passive)
        self.traced = {t: (self.unpack[t], self._keeper(t)) for t in traced}

    def _counts(self) -> dict[str, int]:
        counts = super()._counts()
        writers = self.trace.writers()
        counts.update(("in:" + t, writers) for t in self.traced)
        return counts

    def poll(self) -> None:
        """Keep every traced message of the batches that arrived."""
        traced = self.traced
        for batch in self.trace.batches():
            names = batch.topics
            for i, _stamp_ns, raw in batch.entries:
                got = traced.get(names[i])
                if got is not None:
                    got[1](got[0](raw))

    def close(self) -> None:
        """Destroy the trace reader and the monitor's nodes."""
        self.trace.close()
        self.passive.destroy_node()
        super().close()


class _Watch:
    """The runner's view of a real-time run: the plant's newest state, the latch on
    /msbs/sixdof/safety, the processes lost, and the CPU each process spent."""

    def __init__(
        self,
        monitor: _Monitor,
        procs: list[NodeProcess],
        n: int,
        rig: bool = False,
        respawn: bool = False,
    ) -> None:
        from msbs_graph.safety import SIXDOF_SAFETY, safety_qos
        from msbs_interfaces.msg import SafetyState

        self.monitor, self.procs, self.n, self.rig = monitor, procs, n, rig
        # --respawn: process -> how many times it was started again (None: not asked).
        self.restarts: dict[str, int] | None = {} if respawn else None
        self.measured = list(procs)  # whose CPU `graph` gives (the recorder's too)
        self.states = monitor.got[SIXDOF_STATE]
        self.step = -1  # the newest state seen
        self.first = 0  # the run's first step: on a rig the first state seen (rig_dof6)
        self.latched_wall: float | None = None
        self.lost: list[dict[str, Any]] = []
        # (wall clock, CPU seconds per process) when the first state was seen, and at the end
        self.cpu0: tuple[float, dict[str, float | None]] = (0.0, {})
        self.cpu: tuple[float, dict[str, float | None]] = (0.0, {})
        self.sub = monitor.node.create_subscription(
            SafetyState, SIXDOF_SAFETY, self._on_safety, safety_qos()
        )

    def _on_safety(self, msg: Any) -> None:
        if msg.estopped and self.latched_wall is None:
            self.latched_wall = time.monotonic()

    def _new_states(self) -> bool:
        top = max(self.states) if self.states else -1
        if top <= self.step:
            return False
        if self.step < 0:
            self.cpu0 = _cpu_seconds(self.measured)
            self.first = min(self.states) if self.rig else 0
        self.step = top
        return True

    def _check_processes(self) -> NodeProcess | None:
        """The plant if it ended, or any process that ended before step 0 or refusing its
        parameters (a start-up refusal); any other process that ended is started again
        with --respawn (run_graph._respawn, as the one-axis run does), else lost (the run
        goes on while the plant lands the model)."""
        gone = {x["process"] for x in self.lost}
        again = False
        for p in self.procs:
            if p.poll() is None or p.name in gone:
                continue
            if p is self.procs[0] or self.step < 0 or p.returncode == EXIT_REFUSED:
                return p
            if self.restarts is not None:
                again = True
                continue
            self.lost.append(
                {"process": p.name, "exit_code": p.returncode, "at_step": self.step, "restarts": 0}
            )
            print(
                f"msbs run: {p.name} exited with {p.returncode} at step {self.step}; the plant "
                "lands the model (its command watchdog), the run ends once it has",
                file=sys.stderr,
            )
        if again and self.restarts is not None:
            _respawn(self.procs, None, True, self.restarts, self.lost, self.step)
        return None

    def run(self, stall_s: float, spin: Callable[[float], None]) -> NodeProcess | str | None:
        """Spin until the plant's last state (None), the plant lands the model after a
        loss (None), the plant ends first (it), the bridge refused the rig before step 0
        (rig_dof6.Refused), or no new state for `stall_s` (why)."""
        since = time.monotonic()
        while self.step < self.first + self.n - 1:
            spin(CHECK_S)
            if self._new_states():
                since = time.monotonic()
            if (plant := self._check_processes()) is not None:
                return plant
            if self.rig and self.step < 0 and (why := rig_dof6.refusal(self.monitor.diagnostics)):
                return why
            latched = self.latched_wall
            if self.lost and latched is not None and time.monotonic() - latched > LANDED_TAIL_S:
                return None
            if time.monotonic() - since > stall_s:
                return f"the 6-DOF graph stalled at step {self.step} of {self.n} for {stall_s:g} s"
        spin(0.2)  # the last command and estimate
        return None

    def graph(self, wall: float) -> dict[str, object]:
        """`graph` of the JSON: steps, wall time, the rate and the CPU (module docstring)."""
        (t0, cpu0), (t1, cpu1) = self.cpu0, self.cpu
        cpu: dict[str, float | None] = {}
        again = self.restarts or {}
        for name, c in cpu1.items():  # from step 0 to the end: the share of one CPU
            c0 = cpu0.get(name)
            cpu[name] = None  # also for a process started again: not the same process
            if c is not None and c0 is not None and t1 > t0 and not again.get(name):
                cpu[name] = round(100.0 * (c - c0) / (t1 - t0), 1)
        # The rate from the states' own stamps (the plant's wall clock at each step).
        first, last = self.states.get(self.first), self.states.get(self.step)
        span = 0.0
        if first is not None and last is not None:
            span = (last.stamp_sec - first.stamp_sec) + (
                last.stamp_nanosec - first.stamp_nanosec
            ) * 1e-9
        return {
            "mode": "real time",
            "steps": self.step + 1 - self.first,
            "wall_s": wall,
            "steps_per_s": round(self.step / span, 1) if span > 0 else None,
            "cpu_percent": cpu,
            "lost_nodes": self.lost,
        }


def _cpu_seconds(procs: list[NodeProcess]) -> tuple[float, dict[str, float | None]]:
    """(now, the CPU time [s] (user + system, every thread) each running process has spent,
    and the runner's own (`runner`); None for a process that has ended)."""
    tick = os.sysconf("SC_CLK_TCK")
    now = time.monotonic()
    out: dict[str, float | None] = {"runner": time.process_time()}
    for p in procs:
        out[p.name] = None
        if p.proc is None or p.poll() is not None:
            continue
        try:
            fields = Path(f"/proc/{p.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
            out[p.name] = (int(fields[11]) + int(fields[12])) / tick  # utime, stime
        except (OSError, IndexError, ValueError):
            pass
    return now, out


def _run_graph(
    args: argparse.Namespace,
    values: dict[str, object],
    cmds: list[tuple[str, list[str]]],
    choice: run_defaults.Choice,
    traced: tuple[str, ...],
    recording: Recording | None = None,
) -> int:
    """Start the processes (the recorder first), watch the run, stop them (the recorder
    last, once the nodes' final reports are in), judge it (module docstring); the monitor
    reads the topics `traced` in the loop trace."""
    support = choice.support_priority
    if support and (why := realtime.set_fifo_priority(support)):
        print(f"msbs run: the runner keeps normal scheduling: {why}", file=sys.stderr)
    with _session(lambda context: _TracedMonitor(context, traced)) as (monitor, executor, logs):
        assert isinstance(monitor, _TracedMonitor)

        def spin(seconds: float) -> None:
            # Every callback due within `seconds` (the loop trace's batches, and the
            # topics read directly: 8000 messages a second at 2 kHz in separate processes).
            deadline = time.monotonic() + seconds
            while (left := deadline - time.monotonic()) > 0:
                executor.spin_once(timeout_sec=min(left, CHECK_S))
                monitor.poll()

        procs = [NodeProcess(n, argv, (logs / f"{n}.log").open("w")) for n, argv in cmds]
        n = round(float(args.duration) / _num(values["control_period"]))
        watch = _Watch(monitor, procs, n, bool(getattr(args, "rig", None)), bool(args.respawn))
        try:
            if recording is not None:  # its readiness holds the plant's step 0 until it matched
                watch.measured.append(
                    recording.start((logs / f"{RECORDER}.log").open("w"), support)
                )
            for p in procs:
                p.start()
            wall0 = time.monotonic()
            failure = watch.run(args.timeout or 30.0 + 20.0 * args.duration, spin)
            wall = time.monotonic() - wall0
            watch.cpu = _cpu_seconds(watch.measured)
            stopped = [p for p in procs if p.poll() is None]
            report_hung(stop_all(procs, idle=spin), logs)
            _await_final_reports(monitor, procs, watch, spin)
        finally:
            stop_all(procs)
            if recording is not None:
                recording.stop(spin)
    if isinstance(failure, rig_dof6.Refused):
        print(f"msbs run: {failure}", file=sys.stderr)
        return EXIT_REFUSED
    if failure is not None:
        return _failed(failure, procs, logs)
    graph = watch.graph(wall)
    rig_dof6.rebase(monitor, watch.first)
    graph.update(
        compose=choice.compose,
        processes=[p.name for p in procs],
        monitor_traced=list(traced),
        monitor_trace_lost=monitor.trace.lost_text() or None,
        exit_codes={p.name: p.returncode for p in procs},
        teardown_exit_codes=_teardown_exit_codes(procs, stopped, monitor, logs),
    )
    if watch.restarts is not None:  # --respawn: who was started again, where it rejoined
        graph.update(_restarted(watch.restarts, monitor.diagnostics))
    if recording is None:
        return _judge(args, values, monitor, graph)
    return _judge_recorded(args, values, monitor, graph, recording)


def _judge_recorded(
    args: argparse.Namespace,
    values: dict[str, object],
    monitor: _Monitor,
    graph: dict[str, Any],
    recording: Recording,
) -> int:
    """`_judge` of a run recorded with --bag: the bag stamped and counted against what
    the nodes sent first (its summary in `graph["bag"]`, record_dof6.Recording.finish);
    a bag that lacks messages names them and exits 1 (a held rod) or the verdict's code."""
    try:
        losses = recording.finish(int(graph["steps"]), monitor.diagnostics)
    except (bag.BagError, OSError) as exc:
        losses = [f"the bag {recording.path} could not be checked: {exc}"]
    graph["bag"] = recording.summary
    code = _judge(args, values, monitor, graph)
    if losses:
        print("msbs run: the bag lost messages: " + "; ".join(losses), file=sys.stderr)
        return EXIT_NODE_FAILED if code == EXIT_OK else code
    return code


def _await_final_reports(
    monitor: _Monitor, procs: list[NodeProcess], watch: _Watch, spin: Callable[[float], None]
) -> None:
    """Spin until every node not lost has sent its final report, or FINAL_REPORTS_S."""
    lost = {x["process"] for x in watch.lost}
    names = [n for p in procs if p.name not in lost for n in p.name.split("+")]
    deadline = time.monotonic() + FINAL_REPORTS_S
    while time.monotonic() < deadline and not all(monitor.has_final_report(n) for n in names):
        spin(0.05)


def _fill_gaps(monitor: _Monitor, n: int) -> dict[str, int]:
    """Steps 0..n-1 of every judged topic, a step the monitor missed repeating the one
    before it (the first one seen, before any): how many each topic missed."""
    missed: dict[str, int] = {}
    for topic in monitor.TOPICS:
        got = monitor.got[topic]
        if not got:
            raise RunError(f"the monitor saw nothing on {topic}")
        last = got[min(got)]
        missed[topic] = 0
        for k in range(n):
            if k in got:
                last = got[k]
            else:
                got[k] = last
                missed[topic] += 1
    return missed


def _applied(monitor: _Monitor, n: int) -> np.ndarray:
    """The voltages the coils got over periods 0..n-1 (state k + 1's `voltage`, over
    period k; the last period repeats the one before): the result's voltages, so that
    whether the rod was held is judged on them."""
    v = monitor.series(SIXDOF_STATE, "voltage_0", 10, n)
    return np.vstack([v[1:], v[-1:]])


def _judge(
    args: argparse.Namespace, values: dict[str, object], monitor: _Monitor, graph: dict[str, Any]
) -> int:
    """The run's JSON or table (`msbs sim --dof 6`'s, plus `graph` and `verdict`) and its
    exit code (module docstring)."""
    n = int(graph["steps"])
    try:
        graph["monitor_missed"] = _fill_gaps(monitor, n)
    except RunError as exc:
        print(f"msbs run: {exc}", file=sys.stderr)
        return EXIT_NODE_FAILED
    rig = getattr(args, "rig", None)
    series, invalid = rig_dof6.series(monitor, n) if rig else (_series(monitor, n), 0)
    series["voltages"] = _applied(monitor, n)  # the plant's, not the controller's commands
    if rig:  # the bridge's report, with its samples and late answers as the verdict's
        monitor.diagnostics["plant"] = rig_dof6.judged_report(monitor.diagnostics.get("plant", {}))
    res = _result(values, monitor, n, series)
    res.wall_s = float(graph["wall_s"])
    plant = monitor.diagnostics.get("plant", {})
    controller = monitor.diagnostics.get("controller", {})
    if rig:
        graph["rig"] = rig_dof6.rig_record(rig, plant, invalid)
    steps = int(float(plant.get("step", "0") or 0))
    late = int(float(plant.get("late_commands", "0") or 0))
    graph.update(
        plant_rate_hz=_float(plant.get("mean_rate_hz")),
        # Ticks later than 1.5 periods (the ticker skips the periods overrun, keeping
        # its phase: a rate below 1/T_s), the tick's jitter and the plant process's CPU
        # per step (every node of a composed process, its middleware threads too).
        deadline_misses=_float(plant.get("deadline_misses")),
        jitter_p99_us=_float(plant.get("jitter_p99_us")),
        process_cpu_per_step_us=_float(plant.get("process_cpu_per_cycle_us")),
        late_commands=late,
        late_share_pct=round(100.0 * late / steps, 2) if steps else None,
        loop_latency_us={q: _float(plant.get(f"loop_{q}_us")) for q in ("p50", "p99", "max")},
        plant_guard={key: plant.get(key) for key in _GUARD_KEYS},
        controller={key: controller.get(key) for key in _CONTROLLER_KEYS},
    )
    summary = {
        "mode": "real time",
        "held_in_gap": res.held_in_gap,
        "dt": _num(values["control_period"]),
        "nodes": monitor.diagnostics,
        "lost_nodes": graph["lost_nodes"],
    }
    failures = judge(summary, float(args.late_limit))
    out = sim_dof6.result_json(args, res)
    out.update(graph=graph, verdict=verdict_record(failures, float(args.late_limit)))
    out["failure"] = failure_text(failures)
    if rig:
        out = rig_dof6.strict({**out, "balance": None})  # not measured: null, never NaN
    if args.json:
        print(json.dumps(out))
    else:
        sim_dof6._print_table(out)
        print(f"graph: {graph}")
    return _exit_code(res.lost(), failures, graph)


def _exit_code(lost: str | None, failures: list[Any], graph: dict[str, Any]) -> int:
    """3 when the loop lost the rod or the verdict failed (named on stderr), 1 when a node
    (not lost) exited with an error other than a failed teardown's (run_dof6._node_errors),
    else 0."""
    if lost is not None:
        print(f"msbs run: the 6-DOF loop lost the rod: {lost}", file=sys.stderr)
    if failures:
        print(f"msbs run: the run failed its verdict: {failure_text(failures)}", file=sys.stderr)
    if lost is not None or failures:
        return EXIT_FAILED
    errors = _node_errors(graph)
    if errors:
        print(f"msbs run: a node exited with an error: {errors}", file=sys.stderr)
        return EXIT_NODE_FAILED
    return EXIT_OK


def _float(text: str | None) -> float | None:
    try:
        return float(text) if text is not None else None
    except ValueError:
        return None
