"""The run of `msbs run`: start the node processes (and the recorder) on the claimed DDS
domain, watch them with the runner's Monitor until the plant's last step, stop them in
order (the plant first, the recorder last, once it took what every node sent), and
summarise. Imported only when the command runs (it loads rclpy and every node module)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.signals import SignalHandlerOptions

import msbs_bag as bag
from msbs.params import Value
from msbs.plant.model import PlantSettings
from msbs.runtime import realtime
from msbs.runtime.coil_guard import GUARD_PARAMS
from msbs.runtime.stacks import STACKS_SIGNAL
from msbs_bag import meta as bag_meta
from msbs_bringup import lifecycle_client
from msbs_bringup.node_registry import graph_nodes
from msbs_bringup.processes import (
    STACKS_WAIT_S,
    NodeProcess,
    RunError,
    failed_teardowns,
    report_hung,
    stop_all,
)
from msbs_bringup.progress import Progress
from msbs_bringup.run_monitor import Monitor
from msbs_graph import middleware
from msbs_graph.process import make_executor
from msbs_report import choices
from msbs_report.run_summary import node_lines, print_summary, ran_scenario
from msbs_report.verdict import EXIT_REFUSED, exit_code, failure_text, judge, verdict_record

__all__ = [
    "DRAIN_TIMEOUT_S",
    "FINAL_REPORTS_TIMEOUT_S",
    "GRACE_S",
    "RECORDING_FILE",
    "REJOIN_TIMEOUT_S",
    "RUN_FILE",
    "START_TIMEOUT_S",
    "check_rejoin",
    "run_graph",
]

START_TIMEOUT_S = 60.0  # until the plant publishes step 0
DRAIN_TIMEOUT_S = 60.0  # for the recorder to take what the stopped nodes sent
# For the stopped nodes' final /diagnostics to reach the monitor: the summary's counts
# and the bag's sent-against-recorded check are made of them.
FINAL_REPORTS_TIMEOUT_S = 15.0
RECORDING_FILE = "msbs-recording.json"
# Beside the bag: what the runner knew at the end that the bag does not hold (the nodes'
# final /diagnostics, the processes lost), so `msbs report` gives the run's verdict.
RUN_FILE = "msbs-run.json"
# SIGINT to SIGTERM: a process closes its nodes one after the other, each waiting up to
# FINAL_ACK_WAIT_S + FINAL_REPORT_WAIT_S (4 s) for a loaded recorder and runner to
# acknowledge its last messages and report (up to 3 s is Fast DDS's heartbeat period).
GRACE_S = 10.0
# --respawn: a process started again that has not brought the loop back within this long
# (the plant's step has not moved since) is stopped, its thread stacks in its log, and
# started once more. A full suite's run once stayed at the restart's step for 110 s (the
# new estimator never answered: CI of 7fe4c5d); the stacks say where such a process was.
# A restart takes 2-9 s here (a lockstep estimator SIGKILLed 25 times mid-run).
REJOIN_TIMEOUT_S = 30.0


@dataclass
class _Graph:
    """A run while it goes: the runner's ROS context, monitor and executor, the node
    processes and the recorder, and what has happened to them so far."""

    args: argparse.Namespace
    values: dict[str, object]
    dt: float
    logs: Path | None
    stop: list[int]  # the signals received (SIGINT, SIGTERM)
    context: Context
    monitor: Monitor
    # make_executor's EventsExecutor (a pybind class, no rclpy Executor) or its
    # SingleThreadedExecutor fallback: typed object there, used through add_node,
    # spin_once and shutdown, which both have.
    executor: Any
    node_names: list[str]
    nodes: list[NodeProcess]
    rec: NodeProcess | None
    failure: str = ""
    restarts: dict[str, int] = field(default_factory=dict)
    lost: list[dict[str, Any]] = field(default_factory=list)  # exited, not started again
    # --respawn: process -> (monotonic time, the plant's step) when it was started again,
    # until the loop moves on from that step (_check_rejoin).
    rejoining: dict[str, tuple[float, int]] = field(default_factory=dict)
    refused: lifecycle_client.Refused | None = None  # the bridge's transition, on a rig
    active: bool = False  # the bridge reached ACTIVE (on a rig)

    @property
    def last_step(self) -> int:
        """The plant's last step of the run."""
        return round(self.args.duration / self.dt) - 1

    def spin(self, seconds: float) -> None:
        """Run the monitor's callbacks for `seconds` [s], polling its inputs."""
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            self.executor.spin_once(timeout_sec=min(left, 0.02))
            self.monitor.poll()

    def every_process(self) -> list[NodeProcess]:
        """The node processes and the recorder."""
        return self.nodes + ([self.rec] if self.rec else [])


@dataclass
class _Ending:
    """What stopping a run leaves: the processes still running at the end, those killed,
    the nodes without a final report, the recorder's counts and the monitor's summary."""

    stopped: list[NodeProcess]
    hung: list[NodeProcess]
    missing_finals: list[str]
    recording: dict[str, Any] | None
    summary: dict[str, Any]


def run_graph(
    args: argparse.Namespace,
    values: dict[str, object],
    cmds: list[tuple[str, list[str]]],
    recorder: list[str] | None,
    provenance: dict[str, dict[str, Value]] | None = None,
) -> int:
    """Start the processes `cmds` (and the `recorder`), watch the run until the plant's
    last step, stop them in order, drain the recorder, stamp the bag with `provenance`,
    judge the run (msbs_report.verdict), print the summary; the exit code (0 passed, 1
    the runner failed, 3 the run failed its verdict, 130 interrupted)."""
    dt = PlantSettings.from_values(values).control_period
    stop: list[int] = []
    old = {
        s: signal.signal(s, lambda n, _f: stop.append(n)) for s in (signal.SIGINT, signal.SIGTERM)
    }
    g = _start_runtime(args, values, dt, cmds, recorder, stop)
    progress = Progress(g.last_step + 1, dt)
    try:
        _start_processes(g)
        _watch(g, progress)
    except RunError as exc:
        g.failure = str(exc)
    finally:
        progress.done()
        end = _stop(g, old)
    report_hung(end.hung, g.logs)
    _count_lost(g, end.stopped)
    teardown = _runner_failure(g, end.stopped)
    summary = end.summary
    _describe(g, summary, teardown, end.missing_finals)
    if end.recording is not None:
        _check_recording(g, summary, end.recording, end.missing_finals)
    if summary.get("monitor_missed_states"):
        print(
            f"msbs run: the runner's monitor missed {summary['monitor_missed_states']} of "
            f"the plant's states; the metrics cover the {summary['steps']} it saw",
            file=sys.stderr,
        )
    if g.rec is not None and provenance is not None:
        _stamp_bag(args, provenance)
    return _judge(g, summary)


def _start_runtime(
    args: argparse.Namespace,
    values: dict[str, object],
    dt: float,
    cmds: list[tuple[str, list[str]]],
    recorder: list[str] | None,
    stop: list[int],
) -> _Graph:
    """The runner's side of a run, before any process starts: the log directory
    (--quiet), its own scheduling, its ROS context, monitor and executor, and the
    processes to start (not started yet)."""
    logs = None
    if args.quiet:
        logs = Path("log") / "msbs-run"
        logs.mkdir(parents=True, exist_ok=True)
        print(f"msbs run: node logs in {logs.resolve()}/<node>.log", file=sys.stderr)
    support = int(getattr(args, "support_priority", 0) or 0)
    if support:
        # The monitor is a reliable reader of the loop: under SCHED_FIFO below the loop's
        # (msbs_bringup.run_defaults), set before rclpy starts the middleware's threads so
        # they inherit it; the node processes are started with their own (NodeProcess).
        why = realtime.set_fifo_priority(support)
        if why:
            print(f"msbs run: the runner keeps normal scheduling: {why}", file=sys.stderr)
    context = Context()
    middleware.use_profile()  # before the nodes start: they inherit it
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node_names = [row[2] for row in graph_nodes(bool(args.rig))]
    monitor = Monitor(context, dt, values["compensation"] != "none", len(node_names))
    executor: Any = make_executor("events", context)
    executor.add_node(monitor.node)

    def out(name: str) -> Any:
        return None if logs is None else open(logs / f"{name}.log", "w")

    nodes = [NodeProcess(name, argv, out(name)) for name, argv in cmds]
    rec = NodeProcess("recorder", recorder, out("recorder"), support) if recorder else None
    return _Graph(args, values, dt, logs, stop, context, monitor, executor, node_names, nodes, rec)


def _start_processes(g: _Graph) -> None:
    """Start the recorder, then the node processes; on a rig bring the managed bridge up
    (autostart:=false, run_cmd: configure the key, the socket and the handshake, then
    activate), whose refusal ends the run before step 0."""
    if g.rec is not None:
        g.rec.start()
    for p in g.nodes:
        p.start()
    if not g.args.rig:
        return
    g.refused = lifecycle_client.bring_up(
        g.monitor.node,
        "/plant",
        g.spin,
        lambda: bool(g.stop) or g.nodes[0].poll() is not None,
        lambda: g.monitor.diagnostics.get("plant", {}).get("last_transition_error", ""),
    )
    if g.refused is not None:
        g.failure = f"hardware bridge (/plant): {g.refused.reason}"
    g.active = g.refused is None and not g.stop and g.nodes[0].poll() is None


def _watch(g: _Graph, progress: Progress) -> None:
    """Watch the run until the plant's last step, a signal, a lost process or a
    failure (the plant not starting, the run not ending in time), set in `g.failure`."""
    started = time.monotonic()
    limit = g.args.timeout if g.args.timeout else 30.0 + 20.0 * g.args.duration
    last_step = g.last_step
    monitor = g.monitor
    while not g.stop and g.refused is None:
        g.spin(0.05)
        progress.update(monitor.last_step)
        g.failure = _respawn(
            g.nodes, g.rec, g.args.respawn, g.restarts, g.lost, monitor.last_step, g.rejoining
        )
        _check_rejoin(g)
        if g.lost and not g.failure and g.nodes[0].poll() is None:
            # A loop node is gone: the plant side lands the model (its watchdog holds,
            # ramps to 0 V and latches, msbs.runtime.coil_guard) before the run stops, so
            # the bag and the summary show what the coil got.
            g.spin(_landing_s(g.values))
        if g.failure or g.lost:
            return
        if monitor.last_step >= last_step:
            g.spin(0.2)  # the last command, estimate and diagnostics
            return
        if monitor.first_wall is None:
            if time.monotonic() - started > START_TIMEOUT_S:
                g.failure = f"the plant did not start within {START_TIMEOUT_S:g} s"
                return
        elif time.monotonic() - monitor.first_wall > limit:
            g.failure = f"step {last_step} not reached within {limit:g} s ({_where(g)})"
            return


def _check_rejoin(g: _Graph) -> None:
    """--respawn's rejoin watch of the one-axis run (check_rejoin)."""
    check_rejoin(g.nodes, g.rejoining, g.restarts, g.monitor.last_step, g.spin, lambda: _where(g))


def check_rejoin(
    nodes: list[NodeProcess],
    rejoining: dict[str, tuple[float, int]],
    restarts: Mapping[str, int],
    step: int,
    spin: Callable[[float], None],
    where: Callable[[], str],
) -> None:
    """--respawn: a process of `nodes` started again (in `rejoining`, by `_respawn`) whose
    loop has not moved on from the step it was restarted at (the plant's newest `step`)
    within REJOIN_TIMEOUT_S is said on stderr with `where()` the loop stands, made to
    print its thread stacks to its log (STACKS_SIGNAL) and killed; `_respawn` then starts
    it once more. `spin(seconds)` keeps the runner's callbacks going while it waits."""
    now = time.monotonic()
    for p in nodes:
        if p.name not in rejoining or p.poll() is not None:
            continue
        since, at = rejoining[p.name]
        if step > at:
            del rejoining[p.name]  # the loop moves again: it rejoined
        elif now - since > REJOIN_TIMEOUT_S:
            del rejoining[p.name]
            print(
                f"msbs run: {p.name} (restart {restarts.get(p.name, 0)}) has not brought "
                f"the loop back within {REJOIN_TIMEOUT_S:g} s ({where()}); its thread "
                "stacks go to its log, and it is stopped and started again",
                file=sys.stderr,
            )
            p.signal(STACKS_SIGNAL)
            spin(STACKS_WAIT_S)  # faulthandler writes from a thread of its own, at once
            p.signal(signal.SIGKILL)


def _where(g: _Graph) -> str:
    """Where the loop stands by the nodes' last /diagnostics: the plant's step and resends,
    every other node's last sample (restarted ones said), for a run that stopped moving."""
    parts = []
    for name, kv in sorted(g.monitor.diagnostics.items()):
        node = name.rsplit("/", 1)[-1]
        if "step" in kv:
            parts.append(f"{node} at step {kv['step']}, {kv.get('lockstep_timeouts', '?')} resends")
        elif "sample" in kv:
            again = g.restarts.get(node) or g.restarts.get(_process_of(g, node), 0)
            parts.append(
                f"{node} at sample {kv['sample']}" + (f" (restarted {again})" if again else "")
            )
    return "last reports: " + ("; ".join(parts) if parts else "none")


def _process_of(g: _Graph, node: str) -> str:
    """The process (a name, or names joined by '+') that runs `node`."""
    return next((p.name for p in g.nodes if node in p.name.split("+")), node)


def _stop(g: _Graph, old_handlers: dict[Any, Any]) -> _Ending:
    """Stop the run in order and close the runner's ROS side: the plant first (nothing
    new enters the loop), then the rest of the loop (each node waits for its readers to
    acknowledge everything before it exits), the recorder last, once it has taken what
    every node counted as sent; the signal handlers back as they were."""
    nodes = g.nodes
    stopped = [p for p in nodes if p.poll() is None]  # still running at the end
    hung = stop_all(nodes[:1], GRACE_S, idle=g.spin)
    hung += stop_all(nodes[1:], GRACE_S, idle=g.spin)
    missing_finals = _await_final_reports(g.monitor, g.node_names, g.spin)
    recording = None
    if g.rec is not None:
        recording = _drain_recorder(g.monitor, g.spin)
        hung += stop_all([g.rec], 2 * GRACE_S, idle=g.spin)
    for s, h in old_handlers.items():
        signal.signal(s, h)
    g.monitor.poll()
    summary = g.monitor.summary(g.values, g.last_step)
    g.executor.shutdown()
    g.monitor.close()
    rclpy.try_shutdown(context=g.context)
    realtime.release()  # the runner's SCHED_FIFO, if it took it
    return _Ending(stopped, hung, missing_finals, recording, summary)


def _count_lost(g: _Graph, stopped: list[NodeProcess]) -> None:
    """Lost (the verdict's, not a failure of the runner): besides the process whose exit
    ended the run (_watch), a restarted one that was not brought back: gone again at the
    end, or one of its nodes without a final report (it never rejoined to the end)."""
    for p in g.nodes:
        if not g.restarts.get(p.name) or p.name in {x["process"] for x in g.lost}:
            continue
        if p not in stopped or not all(g.monitor.has_final_report(n) for n in p.name.split("+")):
            g.lost.append(_lost(p, g.restarts, g.monitor.last_step))


def _runner_failure(g: _Graph, stopped: list[NodeProcess]) -> list[NodeProcess]:
    """The processes that failed after they had given the run everything (returned, they
    do not fail it); any other nonzero exit but a lost process's is the runner's failure
    (in `g.failure`, if it has none yet)."""
    lost_names = {x["process"] for x in g.lost}
    bad = [p for p in g.every_process() if p.returncode not in (0, None)]
    teardown = failed_teardowns(bad, stopped, g.monitor.has_final_report, g.logs)
    bad = [p for p in bad if p not in teardown and p.name not in lost_names]
    if bad and not g.failure:
        g.failure = ", ".join(f"{p.name} exited with {p.returncode}" for p in bad)
    return teardown


def _describe(
    g: _Graph, summary: dict[str, Any], teardown: list[NodeProcess], missing_finals: list[str]
) -> None:
    """Add to the monitor's `summary` what ran and how it ended: the case, the nodes'
    last reports, exit codes, restarts, lost processes, the rig's bridge, the nodes
    without a final report (said on stderr too) and those that rejoined."""
    args = g.args
    rejoined = _rejoined(g.monitor.diagnostics)
    summary.update(
        mode="lockstep" if args.lockstep else "real time",
        compose=args.compose,
        preset=args.preset,
        scenario=ran_scenario(args),  # on a rig: the rig's, not the host's --scenario
        controller=args.controller,
        nodes=node_lines(g.monitor.diagnostics),
        exit_codes={p.name: p.returncode for p in g.every_process()},
        restarts=g.restarts,
        teardown_exit_codes={p.name: p.returncode for p in teardown},
        rejoined_at_step=rejoined,
        lost_nodes=g.lost,
        bag=args.bag,
        dt=g.dt,
        **args.dds.summary(),
    )
    if args.rig:
        summary["rig"] = args.rig
        summary["lifecycle"] = (
            {"node": "plant", "failed": g.refused.transition, "reason": g.refused.reason}
            if g.refused is not None
            else {"node": "plant", "state": "active" if g.active else "not brought up"}
        )
    if missing_finals:
        # Their counts are from an earlier report: say so, never pass them off as the run's.
        summary["final_reports_missing"] = missing_finals
        print(
            "msbs run: no final /diagnostics from "
            + ", ".join(missing_finals)
            + f" within {FINAL_REPORTS_TIMEOUT_S:g} s: their counts in the summary are "
            "from an earlier report",
            file=sys.stderr,
        )
    if rejoined:
        # A node that restarted lost its state: the run completed but is not `msbs sim`'s.
        summary["note"] = "restarted: " + ", ".join(
            f"{n} rejoined at step {k}" for n, k in rejoined.items()
        )


def _check_recording(
    g: _Graph, summary: dict[str, Any], recording: dict[str, Any], missing_finals: list[str]
) -> None:
    """The recorder's sent/recorded/lost counts into the summary and beside the bag; a
    loss of the recorder's (not of a node lost with what it held) fails the run."""
    if missing_finals:
        # What those nodes sent is not known: the bag cannot be checked against it.
        recording["sent_unknown_for"] = missing_finals
        # A node that died without its final report took the samples its writers
        # still held for a lagging recorder with it: that loss is the node's, said
        # apart (the verdict names the lost node), not the recorder's.
        dead = {
            key[len("sent:") :]
            for name, kv in g.monitor.diagnostics.items()
            if name.rsplit("/", 1)[-1] in missing_finals
            for key in kv
            if key.startswith("sent:")
        }
        with_node = {t: n for t, n in recording["lost"].items() if t in dead}
        if with_node:
            recording["lost_with_lost_nodes"] = with_node
            recording["lost"] = {t: n for t, n in recording["lost"].items() if t not in with_node}
    summary["recording"] = recording
    _store_recording(Path(g.args.bag), recording)
    if recording["lost"] and not g.failure:
        g.failure = "the bag lost messages: " + ", ".join(
            f"{t} {n} of {recording['sent'][t]}" for t, n in recording["lost"].items()
        )


def _judge(g: _Graph, summary: dict[str, Any]) -> int:
    """The run's verdict and exit code into the summary (and beside the bag), the
    summary printed (text or JSON), the failures said on stderr; the exit code."""
    args = g.args
    limit = None if args.lockstep else float(args.late_limit)
    failures = judge(summary, 100.0 if limit is None else limit)
    code = exit_code(bool(g.failure), bool(g.stop), failures)
    if g.refused is not None and not g.stop:
        code = EXIT_REFUSED  # the bridge refused to start: as parameters refused at start-up
    summary.update(
        verdict=verdict_record(failures, limit),
        failure=g.failure or failure_text(failures) or None,
        exit_code=code,
        chosen=getattr(args, "chosen", None),
    )
    if g.rec is not None:
        _store_run(Path(args.bag), summary)
    if args.json:
        print(json.dumps(summary))
    else:
        print_summary(summary)
    if g.failure:
        print(f"msbs run: {g.failure}", file=sys.stderr)
    for f in failures:
        print(f"msbs run: FAILED ({f.kind}): {f.text}", file=sys.stderr)
    return code


def _stamp_bag(args: argparse.Namespace, params: dict[str, dict[str, Value]]) -> None:
    """Store every node's parameters and the msbs version in the bag (bag_meta)."""
    what = choices.header(args.preset, ran_scenario(args), args.controller, args.duration)
    try:
        bag_meta.stamp(
            args.bag,
            params,
            f"msbs run: {what}, "
            + ("lockstep" if args.lockstep else "real time")
            + f", --compose {args.compose}",
        )
    except (bag.BagError, OSError) as exc:
        print(f"msbs run: {exc}", file=sys.stderr)


def _lost(p: NodeProcess, restarts: dict[str, int], step: int) -> dict[str, Any]:
    """A lost process as the verdict takes it (msbs_report.verdict.judge)."""
    return {
        "process": p.name,
        "exit_code": p.returncode,
        "at_step": step,
        "restarts": restarts.get(p.name, 0),
    }


def _landing_s(values: Mapping[str, object]) -> float:
    """How long the plant side takes to land the model once its controller is gone (its
    command hold and ramp, msbs.runtime.coil_guard), and half a second to report it [s]."""
    total = 0.5
    for name in ("command_hold", "safe_ramp"):
        v = values.get(name, GUARD_PARAMS[name].default)
        total += float(v) if isinstance(v, (int, float)) else 0.0
    return total


def _respawn(
    nodes: list[NodeProcess],
    rec: NodeProcess | None,
    respawn: bool,
    restarts: dict[str, int],
    lost: list[dict[str, Any]],
    step: int,
    rejoining: dict[str, tuple[float, int]] | None = None,
) -> str:
    """A process that exited: with --respawn a loop process other than the plant's is
    started again (as launch's respawn does) and rejoins (when and at which `step` it was
    started again go into `rejoining`); otherwise it is lost (appended to `lost`, at the
    plant's `step`: the run ends and fails its verdict). The recorder exiting is the
    runner's failure (the text returned)."""
    for i, p in enumerate(nodes):
        if p.poll() is None:
            continue
        if not respawn or i == 0:
            lost.append(_lost(p, restarts, step))
            print(
                f"msbs run: {p.name} exited with {p.returncode} at step {step}; the run "
                "ends" + ("" if respawn else " (--respawn starts a loop process again)"),
                file=sys.stderr,
            )
            return ""
        restarts[p.name] = restarts.get(p.name, 0) + 1
        # A participant id no process of the run has had: Fast DDS would give it the dead
        # process's, whose shared-memory port the others' writers may keep (middleware).
        nth = sum(restarts.values())  # of the run's restarts
        participant_id = middleware.respawn_participant_id(nth)
        try:
            env = middleware.respawn_environment(nth)
        except ValueError as exc:  # a bad profile of the user's must not end the run here
            env, why = None, str(exc)
        else:
            why = ""
        if env is not None:
            how = f", DDS participant id {participant_id}"
        elif why:
            how = f"; no fresh DDS participant id for it: {why}"
        elif participant_id is None:
            how = (
                f"; the {middleware.LOCALHOST_PEER_IDS - middleware.FIRST_RESPAWN_ID} fresh "
                "DDS participant ids are used up, so Fast DDS picks one, perhaps a dead "
                "process's (docs/graph.md, 'The middleware profile')"
            )
        else:
            how = ""  # another RMW
        print(
            f"msbs run: {p.name} exited with {p.returncode}; starting it again "
            f"(restart {restarts[p.name]}{how})",
            file=sys.stderr,
        )
        p.start(env)
        if rejoining is not None:
            rejoining[p.name] = (time.monotonic(), step)
    if rec is not None and rec.poll() is not None:
        return f"recorder exited with {rec.returncode}"
    return ""


def _rejoined(diagnostics: Mapping[str, Mapping[str, str]]) -> dict[str, int]:
    """Node -> the step it joined the run at, of the nodes whose last /diagnostics say
    they joined late (restarted: msbs_graph.sequencer's `joined_late`, `joined_at_step`)."""
    return {
        name.rsplit("/", 1)[-1]: int(kv["joined_at_step"])
        for name, kv in diagnostics.items()
        if kv.get("joined_late", "0") != "0"
    }


def _await_final_reports(monitor: Monitor, names: list[str], spin: Any) -> list[str]:
    """Spin until every node in `names` has sent its final report (LoopNode.close marks
    it `final_report`), at most FINAL_REPORTS_TIMEOUT_S; the names still missing one."""
    deadline = time.monotonic() + FINAL_REPORTS_TIMEOUT_S
    while True:
        missing = [n for n in names if not monitor.has_final_report(n)]
        if not missing or time.monotonic() > deadline:
            return missing
        spin(0.05)


def _drain_recorder(monitor: Monitor, spin: Any) -> dict[str, Any]:
    """Wait until the recorder has taken everything the stopped nodes sent (their final
    diagnostics count it), then say what was sent, recorded and lost, per topic."""
    sent: dict[str, int] = {}
    deadline = time.monotonic() + DRAIN_TIMEOUT_S
    while True:
        spin(0.05)
        sent = {}
        for kv in monitor.diagnostics.values():
            for key, value in kv.items():
                if key.startswith("sent:"):
                    sent[key[5:]] = sent.get(key[5:], 0) + int(value)
        taken = {
            k[6:]: n
            for k, n in monitor.board.reports.get("recorder", {}).items()
            if k.startswith("taken:")
        }
        behind = {t: n - taken.get(t, 0) for t, n in sent.items() if n > taken.get(t, 0)}
        if not behind or time.monotonic() > deadline:
            break
    return {"sent": sent, "recorded": {t: taken.get(t, 0) for t in sent}, "lost": behind}


def _store_run(bag_dir: Path, summary: dict[str, Any]) -> None:
    """Beside the bag (RUN_FILE): what the verdict needs that the bag does not hold (the
    nodes' final /diagnostics, the lost processes), and the runner's verdict."""
    keys = ("mode", "dt", "nodes", "lost_nodes", "final_reports_missing", "verdict", "failure")
    if bag_dir.is_dir():
        record = {k: summary.get(k) for k in keys}
        (bag_dir / RUN_FILE).write_text(json.dumps(record, indent=1) + "\n")


def _store_recording(bag_dir: Path, recording: dict[str, Any]) -> None:
    """The sent/recorded/lost counts beside the bag (msbs-recording.json): a bag that
    lost messages says so to whoever opens it later (msbs report reads it)."""
    if bag_dir.is_dir():
        (bag_dir / RECORDING_FILE).write_text(json.dumps(recording, indent=1) + "\n")
