"""`msbs run --dof 6 --lockstep`: the 6-DOF node graph (docs/model-6dof.md Section 16), one
process per node as `ros2 run` starts them (node_registry.SIXDOF_NODES), judged as `msbs
sim --dof 6` judges the offline loop. Without --lockstep the same graph runs in real time,
paced by the plant's 2 kHz tick behind its coil guard, and is judged by what the plant side
did (msbs_bringup.run_dof6_realtime; docs/model-6dof.md Section 17).

The run's values are `msbs sim --dof 6`'s (settings_6dof of --preset, --scenario,
--controller, --seed and --set; a --set name no model table has goes to the nodes that
declare it, lockstep_timeout say). Each node gets the values its table declares that
differ from the preset's defaults, `lockstep:=true`, `executor` (--executor), the plant
`duration` and `wait_for` this runner's monitor, which reads the loop's topics (the
state, C1's pose, the estimates and the commands) and /diagnostics in the runner's own
DDS domain (msbs_bringup.domain).
Once the plant has run `--duration`, the nodes are stopped (SIGINT, msbs_bringup.processes)
and the recorded series become a SixDofResult: the JSON or table is `msbs sim --dof 6`'s,
with the same numbers for the same settings (the lockstep graph is the offline loop, bit
for bit: tests/graph/test_sixdof_graph.py), plus `graph` (the processes' exit codes, the
steps, the wall time). Three figures are the graph's own, not bit for bit the offline
run's: `condition_number_max` is the largest the plant, the estimator and the controller
report in their diagnostics (6 significant digits) over the K-table cells each visited (the
offline loop shares one table: the union of the three is its cells), `table_nodes` the
plant's table alone, and roll's `rate_max_rad_s` is e . omega of the states (the offline
e . L / J_xx: equal to rounding); `wall_s` and the real-time factor are the graph's, from
the processes' start (`cpu_s` 0: the CPU is the nodes').

Exit codes: 0 held; 1 a node failed (a process that exited non-zero only in its teardown,
after it was stopped and its nodes' final reports came, does not: it is named on stderr and
in `graph.teardown_exit_codes`, processes.failed_teardowns), or the graph stalled (no step
for the timeout); 2 a
refused option or parameter (including a node's start-up refusal: its line is printed); 3
the loop lost the rod (named on stderr; in real time also the verdict's failures: the
plant's e-stop, its safe policy, a lost node, late commands). Refused: --respawn with
--compose all (the loop is one process there: the plant's, never started again; real time
restarts as lockstep does, run_dof6_realtime), --rig with --lockstep (on a rig the run is
real time: run_dof6_realtime), and --compose other than none with --lockstep (real time
takes all, pairs and none).

`--write-params FILE` writes the run's nodes' every parameter for these settings as a ros2
parameter file (one section per node, each value with its unit and range: the one-axis
run's, msbs_bringup.node_params.params_yaml) and exits; `--params-file FILE` reads one back,
checked against the 6-DOF nodes' tables before anything starts (msbs_bringup.params_file,
with the one-axis rules: a name no node of its section declares, a value of the wrong type
or out of range, a section naming no node of the 6-DOF graph are refused naming them;
--set, --seed and the options given win over it). Lockstep and real time alike (`case`,
`write_params`: one reading of the options and the file for both); a real-time file holds
the plant's `lockstep: false` (the others' true) and the scheduling the runner picks as
comments, and on --rig it is the rig graph's (the 6-DOF bridge as node plant, no
pose_sensor: a pose_sensor section is refused naming it, as the one-axis rig run refuses
ccd_sensor's). A file written and read back runs what the same --set values run
(tests/graph/test_run_dof6_params.py, lockstep; tests/graph/test_run_dof6_realtime_params.py,
real time: the same processes' argv in every --compose layout and on --rig).

`--respawn` starts a loop node other than the plant that exits mid-run (killed, crashed;
not one refusing its parameters) again, as the one-axis run does
(msbs_bringup.run_graph._respawn); it rejoins through its Sequencer's late-join rules
(msbs.loop.lockstep: at the first step whose inputs are all there, back to an earlier one
when those come), so the run completes, but with that node's state lost it no longer
equals `msbs sim --dof 6`. `graph` says `restarts` (process -> how many) and
`rejoined_at_step` (node -> the step it joined at, from its diagnostics), and `note`.
`--live [PORT]` adds the live view in a process of its own (`live_view` with `dof:=6`:
every axis, the references and deviations, the estimates, the ten coil voltages, served to
Foxglove decimated to its rate_hz; msbs_bringup.live_dof6, docs/live-view.md), in lockstep
and in real time; it only reads (never a loop topic's writer), the plant's step 0 does not
wait for it, and it is stopped with the nodes (`_live`).
`--bag DIR` records the run (msbs_bringup.record_dof6: the recorder node on the 6-DOF topics,
the bag stamped with the run's settings, its counts checked against the steps; a loss is
named and exits 1).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

import msbs_bag as bag
from msbs.params import ParamError, ParamTable, Value, parse_assignment
from msbs.sixdof.simulator import (
    SIXDOF_OFFLINE_SCENARIOS,
    SIXDOF_PARAMS_ALL,
    SIXDOF_SCENARIOS,
    SixDofResult,
    settings_6dof,
)
from msbs.topics import DIAGNOSTICS, SIXDOF_COMMAND, SIXDOF_ESTIMATE, SIXDOF_POSE, SIXDOF_STATE
from msbs_bringup import domain, params_file, record_dof6, run_defaults, sim_dof6
from msbs_bringup.node_params import node_parameters
from msbs_bringup.node_registry import MONITOR, SIXDOF_NODES, Row
from msbs_bringup.processes import (
    NodeProcess,
    RunError,
    executable,
    failed_teardowns,
    report_hung,
    stop_all,
)
from msbs_bringup.run_graph import _rejoined, _respawn, check_rejoin
from msbs_graph.parameters import ros_value
from msbs_report import report_dof6
from msbs_report.verdict import EXIT_FAILED, EXIT_OK, EXIT_REFUSED

__all__ = ["Case", "case", "commands", "node_values", "run", "write_params"]

# Options of `msbs run` the 6-DOF graph does not take yet (dest -> option): none today.
_NOT_YET: dict[str, str] = {}
EXIT_NODE_FAILED = 1


def _refuse(args: argparse.Namespace) -> None:
    """ParamError naming an option the 6-DOF graph does not take (module docstring)."""
    for dest, option in _NOT_YET.items():
        if getattr(args, dest, None):
            raise ParamError(
                f"{option} is not offered with --dof 6 yet (the one-axis graph has it)"
            )
    if getattr(args, "respawn", False) and getattr(args, "compose", None) == "all":
        raise ParamError(
            "--respawn with --compose all: the four nodes are one process there, the "
            "plant's, which is never started again; give --compose pairs or none"
        )
    if args.lockstep and getattr(args, "rig", None):
        raise ParamError(
            "--rig with --dof 6 runs in real time only so far (drop --lockstep): the rig "
            "steps on its own clock"
        )
    if args.lockstep and getattr(args, "compose", None) not in (None, "none"):
        raise ParamError(
            "--compose with --dof 6 --lockstep: one process per node (none) only; in real "
            "time all, pairs or none"
        )
    scenarios = {**SIXDOF_SCENARIOS, **SIXDOF_OFFLINE_SCENARIOS}  # liftoff: the nodes model it
    if args.scenario not in scenarios:
        raise ParamError(f"--scenario {args.scenario}: with --dof 6 allowed {', '.join(scenarios)}")


def node_values(
    values: dict[str, object],
    extra: dict[str, object],
    tables: dict[str, ParamTable],
    given: Iterable[str] = (),
    per_node: Mapping[str, Mapping[str, Value]] | None = None,
    keep: Iterable[str] | None = None,
    full: bool = False,
) -> dict[str, dict[str, Value]]:
    """Per node, the run's values its table declares that differ from the preset's
    defaults, then `extra` (node-only names, each refused unless some node declares it),
    then `per_node` (a params file's values for one node alone); the names in `keep`
    (by default every name of `extra`) even at their default, every parameter if `full`
    (node_params.node_parameters).
    `given`: the model names the user set; one that no node declares is refused (`msbs
    sim --dof 6` models it, the graph would silently run without it). The support
    (sixdof_plant_sim) and the lift-off reference (sixdof_controller) are the nodes'."""
    for name in extra:
        if not any(name in t for t in tables.values()):
            raise ParamError(f"unknown parameter {name!r} for the 6-DOF graph")
    for name in given:
        if not any(name in t for t in tables.values()):
            raise ParamError(
                f"{name}: `msbs sim --dof 6` models it, the 6-DOF graph's nodes do not (yet)"
            )
    keep = set(extra) if keep is None else keep
    return node_parameters(values, extra, full, keep=keep, per_node=per_node, tables=tables)


def commands(
    params: dict[str, dict[str, Value]], rows: tuple[Row, ...] = SIXDOF_NODES
) -> list[tuple[str, list[str]]]:
    """(node name, argv) of each process of `rows` (the rig's: node_registry.sixdof_nodes),
    as `ros2 run` starts it."""
    out = []
    for pkg, exe, name, _target in rows:
        argv = [str(executable(pkg, exe)), "--ros-args"]
        for k, v in params[name].items():
            argv += ["-p", f"{k}:={ros_value(v)}"]
        out.append((name, argv))
    return out


def _split(args: argparse.Namespace) -> tuple[dict[str, object], dict[str, object]]:
    """(model overrides for settings_6dof, node-only parameters) of --seed and --set."""
    model: dict[str, object] = {}
    extra: dict[str, object] = {}
    if args.seed is not None:
        model.update(sensor_seed=args.seed, disturbance_seed=args.seed)
    for text in args.set:
        name, value = parse_assignment(text)
        (model if name in SIXDOF_PARAMS_ALL else extra)[name] = value
    return model, extra


@dataclasses.dataclass(frozen=True)
class Case:
    """A 6-DOF run's values, lockstep and real time alike (`case`): `model` (settings_6dof's
    overrides: --seed, --set, the file's), `extra` (node-only values: the runner's own, the
    --set and the file's), `values` (settings_6dof's), `tables` (node -> table), `per_node`
    (values for one node alone: the file's own sections, the runner's `node_owned`),
    `from_file` (every name the file gives the run) and `keep` (names passed even at their
    defaults)."""

    model: dict[str, object]
    extra: dict[str, object]
    values: dict[str, object]
    tables: dict[str, ParamTable]
    per_node: dict[str, dict[str, Value]]
    from_file: dict[str, Value]
    keep: set[str]


def case(
    args: argparse.Namespace,
    owned: Mapping[str, object],
    rig: bool = False,
    node_owned: Mapping[str, Mapping[str, Value]] | None = None,
) -> Case:
    """The run's values from --seed, --set, the runner's own node values `owned` (and
    `node_owned`: node -> those it sets on that node alone, the real-time plant's
    `lockstep` false) and --params-file (params_file.apply over the 6-DOF graph, the rig's
    with `rig`, and the case named after it: params_file.name_case); ParamError for a
    refused file, before anything starts."""
    model, extra = _split(args)
    extra.update(owned)
    graph = params_file.sixdof_graph(rig)
    # The file's values where the command line left them; per_node: one node's alone.
    per_node, from_file = (
        params_file.apply(args, model, extra, graph, node_owned) if args.params_file else ({}, {})
    )
    for node, own in (node_owned or {}).items():
        per_node.setdefault(node, {}).update(own)
    values = settings_6dof(args.preset, args.scenario, args.controller, model)
    if args.params_file:
        params_file.name_case(args, values, graph)
    # Passed even at their defaults: the runner's own and the --set node-only values,
    # and the scheduling the file gives (a lockstep node takes it only when given; in
    # real time a given value is not the runner's to choose). The file's other values at
    # their defaults are left out: a written file holds every parameter, and rcl cannot
    # parse an empty text's `-p calibration_file:=` (msbs_graph.parameters.ros_value).
    keep = (set(extra) - set(from_file)) | (set(from_file) & set(run_defaults.SCHEDULING))
    return Case(model, extra, values, dict(graph.tables), per_node, from_file, keep)


def run(args: argparse.Namespace) -> int:
    """Run the 6-DOF graph in lockstep, or in real time (module docstring); the exit code."""
    _refuse(args)
    if not args.lockstep:
        from msbs_bringup import run_dof6_realtime  # it builds on this module's pieces

        return run_dof6_realtime.run(args)
    owned = {"lockstep": True, "executor": args.executor, "duration": float(args.duration)}
    c = case(args, owned)
    if args.write_params:
        return write_params(args, c, "lockstep")
    values, extra = c.values, c.extra
    extra["wait_for"] = MONITOR + (f",{record_dof6.RECORDER}" if args.bag else "")
    c.keep.add("wait_for")
    recording = None
    try:
        params = node_values(values, extra, c.tables, c.model, c.per_node, c.keep)
        cmds = commands(params) + _live(args)
        if args.bag:
            full = record_dof6.full_parameters(values, extra, c.tables)
            recording = record_dof6.Recording(args, values, full)
    except RunError as exc:
        print(f"msbs run: {exc}", file=sys.stderr)
        return EXIT_REFUSED
    if args.dry_run:
        for _name, argv in ([(None, recording.argv)] if recording else []) + cmds:
            print(" ".join(argv))
        return EXIT_OK
    dds = domain.claim()
    dds.apply()
    print(f"msbs run: DDS domain {dds.describe()}", file=sys.stderr)
    with dds:
        return _run_graph(args, values, cmds, recording)


def _live(args: argparse.Namespace) -> list[tuple[str, list[str]]]:
    """--live: the live view's process, the one-axis run's command serving the 6-DOF
    topics (run_cmd._live_argv, RunError for a port that is taken). A process of its own
    at normal scheduling: its Foxglove server and JSON encoding never share the loop's
    interpreter or CPU priority; not in `wait_for` (step 0 never waits for it); after the
    loop's processes in the list (started after them, stopped with them)."""
    if getattr(args, "live", None) is None:
        return []
    from msbs_bringup.run_cmd import _live_argv  # run_cmd imports this module

    return [("live_view", _live_argv(args, dof=6))]


def write_params(
    args: argparse.Namespace, c: Case, mode: str, picked: Mapping[str, str] | None = None
) -> int:
    """--write-params: every parameter of the run's nodes (`c`, of `mode`: lockstep, real
    time, a rig), as the one-axis run writes its nodes' (the plant's duration and wait_for
    at their defaults: msbs run sets them; the scheduling not given left to the reader's
    run, as comments saying what it picks: run_cmd._scheduling_notes, each followed by
    `picked`'s word on how, by name)."""
    from msbs_bringup.run_cmd import _scheduling_notes

    owned = {k: v for k, v in c.extra.items() if k not in ("wait_for", "duration")}
    full = node_values(c.values, owned, c.tables, c.model, c.per_node, full=True)
    title = (
        f"msbs parameters: --dof 6, preset {args.preset}, scenario {args.scenario}, "
        f"controller {args.controller}, {mode}"
    )
    notes = _scheduling_notes(args, c.keep, c.from_file)
    for name, how in (picked or {}).items():
        if " picks " in notes.get(name, ""):
            notes[name] += how
    params_file.write(args.write_params, full, title, c.tables, notes)
    return EXIT_OK


class _Monitor:
    """The runner's node: every message of the loop's topics it judges, by step, and the
    nodes' last /diagnostics; its readiness report makes the plant wait for it."""

    TOPICS = (SIXDOF_STATE, SIXDOF_POSE, SIXDOF_ESTIMATE, SIXDOF_COMMAND)

    def __init__(self, context: Any, direct: tuple[str, ...] = TOPICS) -> None:
        """The monitor's node in `context`, reading the topics `direct` (of TOPICS) over
        DDS (the others are a subclass's: run_dof6_realtime reads them in the loop trace)."""
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.node import Node

        from msbs_graph import wire
        from msbs_graph.qos import diagnostics_qos, input_qos
        from msbs_graph.readiness import Readiness
        from msbs_interfaces.msg import (
            CoilCommands,
            PoseMeasurement,
            SixDofPlantState,
            WrenchEstimate,
        )

        self.node = Node(MONITOR, context=context)
        types = (SixDofPlantState, PoseMeasurement, WrenchEstimate, CoilCommands)
        self.fields = {t: wire.codec(m).fields for t, m in zip(self.TOPICS, types, strict=True)}
        self.unpack = {t: wire.codec(m).unpack for t, m in zip(self.TOPICS, types, strict=True)}
        self.got: dict[str, dict[int, Any]] = {t: {} for t in self.TOPICS}
        self.subs = {
            t: self.node.create_subscription(
                m, t, self._taker(t, self.unpack[t]), input_qos(True), raw=True
            )
            for t, m in zip(self.TOPICS, types, strict=True)
            if t in direct
        }
        self.diagnostics: dict[str, dict[str, str]] = {}
        self.diag_sub = self.node.create_subscription(
            DiagnosticArray, DIAGNOSTICS, self._on_diagnostics, diagnostics_qos()
        )
        self.readiness = Readiness(self.node, self._counts)
        self._steps = 0

    def _taker(self, topic: str, unpack: Callable[[bytes], Any]) -> Callable[[bytes], None]:
        take = self._keeper(topic)
        return lambda raw: take(unpack(raw))

    def _keeper(self, topic: str) -> Callable[[Any], None]:
        """Keep a record of `topic` by its step (the first copy of a step)."""
        got = self.got[topic]
        state = topic == SIXDOF_STATE

        def take(rec: Any) -> None:
            got.setdefault(rec.step if state else rec.sample_index, rec)

        return take

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            name = status.name.rsplit(":", 1)[-1].strip().lstrip("/")
            self.diagnostics[name] = {kv.key: kv.value for kv in status.values}

    def _counts(self) -> dict[str, int]:
        return {"in:" + t: s.get_publisher_count() for t, s in self.subs.items()}

    def series(self, topic: str, first: str, width: int, n: int) -> np.ndarray:
        """Fields `first` ... (`width` of them) of steps 0..n-1 of `topic`, as rows."""
        j = self.fields[topic].index(first)
        return np.array([self.got[topic][k][j : j + width] for k in range(n)], dtype=float)

    def steps(self) -> int:
        """How many consecutive steps from 0 have every judged topic (kept: each call
        looks only past the last count)."""
        n = self._steps
        while all(n in self.got[t] for t in self.TOPICS):
            n += 1
        self._steps = n
        return n

    def has_final_report(self, node: str) -> bool:
        """Whether `node`'s final report has come (msbs_graph.shutdown marks it
        `final_report`), as the one-axis run's Monitor.has_final_report."""
        return self.diagnostics.get(node, {}).get("final_report") == "true"

    def close(self) -> None:
        """Destroy the monitor's node."""
        self.node.destroy_node()


@contextlib.contextmanager
def _session(
    make: Callable[[Any], _Monitor] = _Monitor,
) -> Iterator[tuple[_Monitor, Any, Path]]:
    """A run's ROS side (lockstep and real time alike): rclpy in a context of its own
    (with the Fast DDS profile of every msbs process), the runner's monitor on an events
    executor, and a new folder for the node logs (named on stderr); (monitor, executor,
    logs folder), all shut down on exit (the monitor's series stay readable). `make`
    builds the monitor in the context (the real-time run's reads the loop trace)."""
    import rclpy
    from rclpy.context import Context

    from msbs_graph import make_executor, middleware

    middleware.use_profile()
    context = Context()
    rclpy.init(context=context)
    logs = Path(tempfile.mkdtemp(prefix="msbs-run-dof6-"))
    print(f"msbs run: node logs in {logs}", file=sys.stderr)
    monitor = make(context)
    executor: Any = make_executor("events", context)
    executor.add_node(monitor.node)
    try:
        yield monitor, executor, logs
    finally:
        executor.remove_node(monitor.node)
        monitor.close()
        executor.shutdown()
        rclpy.shutdown(context=context)


def _run_graph(
    args: argparse.Namespace,
    values: dict[str, object],
    cmds: list[tuple[str, list[str]]],
    recording: record_dof6.Recording | None = None,
) -> int:
    """Start the processes (the recorder first), watch the run, stop them (the recorder
    last), judge it (module docstring)."""
    with _session() as (monitor, executor, logs):

        def spin(seconds: float) -> None:
            executor.spin_once(timeout_sec=seconds)

        procs = [NodeProcess(n, argv, (logs / f"{n}.log").open("w")) for n, argv in cmds]
        watched = list(procs)
        try:
            if recording is not None:
                log = (logs / f"{record_dof6.RECORDER}.log").open("w")
                watched.append(recording.start(log))
            for p in procs:
                p.start()
            n = round(float(args.duration) / _num(values["control_period"]))
            wall0 = time.monotonic()
            stall_s = args.timeout or 30.0 + 20.0 * args.duration
            restarts: dict[str, int] | None = {} if args.respawn else None
            failure = _watch(monitor, watched, n, stall_s, spin, restarts)
            wall = time.monotonic() - wall0
            stopped = [p for p in procs if p.poll() is None]
            report_hung(stop_all(procs, idle=spin), logs)
            deadline = time.monotonic() + 3.0  # the final reports, sent as the nodes stop
            while time.monotonic() < deadline and not _reported(monitor):
                spin(0.05)
        finally:
            stop_all(procs)
            if recording is not None:
                recording.stop(spin)
    codes = {p.name: p.returncode for p in procs}
    if failure is not None:
        return _failed(failure, watched, logs)
    graph: dict[str, object] = {
        "steps": n,
        "wall_s": wall,
        "exit_codes": codes,
        "teardown_exit_codes": _teardown_exit_codes(procs, stopped, monitor, logs),
    }
    graph.update(_restarted(restarts or {}, monitor.diagnostics))
    if recording is None:
        return _judge(args, values, monitor, n, graph)
    return _judge_recorded(args, values, monitor, n, graph, recording)


def _judge_recorded(
    args: argparse.Namespace,
    values: dict[str, object],
    monitor: _Monitor,
    n: int,
    graph: dict[str, object],
    recording: record_dof6.Recording,
) -> int:
    """`_judge` of a run recorded with --bag: the bag stamped and counted first (its
    summary in `graph`); a bag that lost messages names them and exits 1 (a held rod)."""
    try:
        losses = recording.finish(n, monitor.diagnostics)
    except (bag.BagError, OSError) as exc:
        losses = [f"the bag {recording.path} could not be checked: {exc}"]
    graph["bag"] = recording.summary
    code = _judge(args, values, monitor, n, graph)
    if losses:
        print("msbs run: the bag lost messages: " + "; ".join(losses), file=sys.stderr)
        return EXIT_NODE_FAILED if code == EXIT_OK else code
    return code


def _watch(
    monitor: _Monitor,
    procs: list[NodeProcess],
    n: int,
    stall_s: float,
    spin: Callable[[float], None],
    restarts: dict[str, int] | None = None,
) -> NodeProcess | str | None:
    """Spin until the monitor has `n` steps: None; a process that ended first (with
    --respawn, `restarts` given, one that `_ended` does not start again); or why the
    graph stalled (no new step for `stall_s` wall seconds)."""
    last, since = -1, time.monotonic()
    rejoining: dict[str, tuple[float, int]] = {}  # --respawn: run_graph.check_rejoin
    while (k := monitor.steps()) < n:
        if (ended := _ended(procs, restarts, k, rejoining)) is not None:
            return ended
        if restarts is not None:
            check_rejoin(
                procs, rejoining, restarts, k, spin, lambda: f"the monitor has {k} steps of {n}"
            )
        if k != last:
            last, since = k, time.monotonic()
        elif time.monotonic() - since > stall_s:
            return f"the 6-DOF graph stalled at step {k} of {n} for {stall_s:g} s"
        spin(0.02)
    return None


def _ended(
    procs: list[NodeProcess],
    restarts: dict[str, int] | None,
    step: int,
    rejoining: dict[str, tuple[float, int]] | None = None,
) -> NodeProcess | None:
    """The process whose exit ends the run, or None. With --respawn (`restarts`: process
    -> restarts so far) a loop node other than the plant (`procs` holds the loop's nodes
    in SIXDOF_NODES order, then the recorder) that exited otherwise than refusing its
    parameters is started again, as the one-axis run does (run_graph._respawn)."""
    loop = len(SIXDOF_NODES)
    for i, p in enumerate(procs):
        again = restarts is not None and 0 < i < loop and p.returncode != EXIT_REFUSED
        if p.poll() is not None and not again:
            return p
    if restarts is not None:
        _respawn(procs[:loop], None, True, restarts, [], step, rejoining)
    return None


def _restarted(restarts: dict[str, int], diagnostics: dict[str, dict[str, str]]) -> dict[str, Any]:
    """`graph`'s `restarts` and `rejoined_at_step` (node -> the step it joined at), as the
    one-axis summary's (run_graph), and a `note` if a node rejoined (said on stderr too)."""
    rejoined = _rejoined(diagnostics)
    out: dict[str, Any] = {"restarts": restarts, "rejoined_at_step": rejoined}
    if rejoined:
        # The node's state was lost: the run completed, but is not `msbs sim --dof 6`'s.
        out["note"] = "restarted: " + ", ".join(
            f"{name} rejoined at step {k}" for name, k in rejoined.items()
        )
        print(f"msbs run: {out['note']} (the run no longer equals msbs sim)", file=sys.stderr)
    return out


def _teardown_exit_codes(
    procs: list[NodeProcess], stopped: list[NodeProcess], monitor: _Monitor, logs: Path
) -> dict[str, int | None]:
    """The processes of `procs` (`stopped`: those still running when the run was stopped)
    that exited non-zero only in their teardown, after all their nodes' final reports
    (processes.failed_teardowns, said on stderr), by name: their exit codes, which do not
    fail the run (the one-axis runner's rule, docs/graph.md)."""
    bad = [p for p in procs if p.returncode not in (0, None)]
    done = failed_teardowns(bad, stopped, monitor.has_final_report, logs)
    return {p.name: p.returncode for p in done}


def _node_errors(graph: dict[str, Any]) -> dict[str, int]:
    """The exit codes of `graph` that fail the run: non-zero, other than a failed
    teardown's (`teardown_exit_codes`)."""
    teardown = graph.get("teardown_exit_codes") or {}
    return {
        name: code
        for name, code in graph["exit_codes"].items()
        if code not in (0, None) and name not in teardown
    }


def _reported(monitor: _Monitor) -> bool:
    # Every node's final report is in (msbs_graph.shutdown marks it `final_report`).
    return all(monitor.has_final_report(row[2]) for row in SIXDOF_NODES)


def _failed(failure: NodeProcess | str, procs: list[NodeProcess], logs: Path) -> int:
    """Say what failed (a node's last log lines); 2 for a node's start-up refusal."""
    if isinstance(failure, str):
        print(f"msbs run: {failure}", file=sys.stderr)
        return EXIT_NODE_FAILED
    tail = (logs / f"{failure.name}.log").read_text().strip().splitlines()[-3:]
    print(
        f"msbs run: {failure.name} exited with {failure.returncode} before the run ended: "
        + " | ".join(tail),
        file=sys.stderr,
    )
    return EXIT_REFUSED if failure.returncode == EXIT_REFUSED else EXIT_NODE_FAILED


def _judge(
    args: argparse.Namespace,
    values: dict[str, object],
    monitor: _Monitor,
    n: int,
    graph: dict[str, object],
) -> int:
    """The run's JSON or table (`msbs sim --dof 6`'s, plus `graph`) and its exit code."""
    res = _result(values, monitor, n)
    wall = graph["wall_s"]
    res.wall_s = float(wall) if isinstance(wall, float) else 0.0  # the graph's, from step 0
    out = sim_dof6.result_json(args, res)
    out["graph"] = graph
    if args.json:
        print(json.dumps(out))
    else:
        sim_dof6._print_table(out)
        print(f"graph: {graph}")
    reason = res.lost()
    if reason is not None:
        print(f"msbs run: the 6-DOF loop lost the rod: {reason}", file=sys.stderr)
        return EXIT_FAILED
    errors = _node_errors(graph)
    if errors:
        print(f"msbs run: a node exited with an error: {errors}", file=sys.stderr)
        return EXIT_NODE_FAILED
    return EXIT_OK


def _series(m: _Monitor, n: int) -> dict[str, np.ndarray]:
    """The monitor's series of steps 0..n-1 by msbs_report.report_dof6.series_result's
    names."""
    return {
        "pose": np.hstack(
            [m.series(SIXDOF_STATE, "pose_position_x", 3, n), m.series(SIXDOF_STATE, "pitch", 2, n)]
        ),
        "measured": m.series(SIXDOF_POSE, "position_x", 5, n),
        "roll": m.series(SIXDOF_STATE, "roll", 1, n)[:, 0],
        "angular_velocity": m.series(SIXDOF_STATE, "twist_angular_x", 3, n),
        "currents": m.series(SIXDOF_STATE, "current_0", 10, n),
        "voltages": m.series(SIXDOF_COMMAND, "voltage_0", 10, n),
        "loads": m.series(SIXDOF_STATE, "load_axes_0", 5, n),
        "estimates": m.series(SIXDOF_ESTIMATE, "estimate_0", 5, n),
        "demand": m.series(SIXDOF_COMMAND, "demand_0", 5, n),
        "achieved": m.series(SIXDOF_COMMAND, "achieved_0", 5, n),
        "unmet": m.series(SIXDOF_COMMAND, "unmet", 1, n)[:, 0] > 0.5,
        "in_gap": m.series(SIXDOF_STATE, "in_gap", 1, n)[:, 0] > 0.5,
    }


def _result(
    values: dict[str, object], m: _Monitor, n: int, series: dict[str, np.ndarray] | None = None
) -> SixDofResult:
    """The recorded series (`series`, else the monitor's: `_series`) as `simulate_6dof`
    returns them, with the whole-loop verdicts of the run's values and the nodes'
    reported figures (msbs_report.report_dof6, which reads a bag's the same way)."""
    res = report_dof6.series_result(values, _series(m, n) if series is None else series, n)
    report_dof6.reported_figures(res, m.diagnostics)
    return res


def _num(value: object) -> float:
    """A resolved numeric value as a float (settings_6dof checked it)."""
    if not isinstance(value, int | float):
        raise ParamError(f"expected a number, got {value!r}")
    return float(value)
