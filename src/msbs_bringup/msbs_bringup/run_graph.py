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
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.signals import SignalHandlerOptions

import msbs_bag as bag
from msbs.params import Value
from msbs.runtime import realtime
from msbs.runtime.coil_guard import GUARD_PARAMS
from msbs_bag import meta as bag_meta
from msbs_bringup import lifecycle_client
from msbs_bringup.node_registry import graph_nodes
from msbs_bringup.processes import NodeProcess, RunError, stop_all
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
    "RUN_FILE",
    "START_TIMEOUT_S",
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
    dt = float(values["control_period"])  # type: ignore[arg-type]
    last_step = round(args.duration / dt) - 1
    stop: list[int] = []
    old = {
        s: signal.signal(s, lambda n, _f: stop.append(n)) for s in (signal.SIGINT, signal.SIGTERM)
    }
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
    executor = make_executor("events", context)
    executor.add_node(monitor.node)  # type: ignore[attr-defined]

    def spin(seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            executor.spin_once(timeout_sec=min(left, 0.02))  # type: ignore[attr-defined]
            monitor.poll()

    def out(name: str) -> Any:
        return None if logs is None else open(logs / f"{name}.log", "w")

    nodes = [NodeProcess(name, argv, out(name)) for name, argv in cmds]
    rec = NodeProcess("recorder", recorder, out("recorder"), support) if recorder else None
    failure = ""
    progress = Progress(last_step + 1, dt)
    restarts: dict[str, int] = {}
    lost: list[dict[str, Any]] = []  # processes that exited and were not started again
    refused: lifecycle_client.Refused | None = None  # the bridge's transition, on a rig
    active = False  # the bridge reached ACTIVE (on a rig)
    try:
        if rec is not None:
            rec.start()
        for p in nodes:
            p.start()
        if args.rig:
            # The managed bridge (autostart:=false, run_cmd): configure (the key, the socket,
            # the handshake), then activate; a refusal ends the run before step 0.
            refused = lifecycle_client.bring_up(
                monitor.node,
                "/plant",
                spin,
                lambda: bool(stop) or nodes[0].poll() is not None,
                lambda: monitor.diagnostics.get("plant", {}).get("last_transition_error", ""),
            )
            if refused is not None:
                failure = f"hardware bridge (/plant): {refused.reason}"
            active = refused is None and not stop and nodes[0].poll() is None
        started = time.monotonic()
        limit = args.timeout if args.timeout else 30.0 + 20.0 * args.duration
        while not stop and refused is None:
            spin(0.05)
            progress.update(monitor.last_step)
            failure = _respawn(nodes, rec, args.respawn, restarts, lost, monitor.last_step)
            if lost and not failure and nodes[0].poll() is None:
                # A loop node is gone: the plant side lands the model (its watchdog holds,
                # ramps to 0 V and latches, msbs.runtime.coil_guard) before the run stops, so
                # the bag and the summary show what the coil got.
                spin(_landing_s(values))
            if failure or lost:
                break
            if monitor.last_step >= last_step:
                spin(0.2)  # the last command, estimate and diagnostics
                break
            if monitor.first_wall is None:
                if time.monotonic() - started > START_TIMEOUT_S:
                    failure = f"the plant did not start within {START_TIMEOUT_S:g} s"
                    break
            elif time.monotonic() - monitor.first_wall > limit:
                failure = f"step {last_step} not reached within {limit:g} s"
                break
    except RunError as exc:
        failure = str(exc)
    finally:
        progress.done()
        # The plant first (nothing new enters the loop), then the rest of the loop: each
        # node waits for its readers to acknowledge everything before it exits; the
        # recorder last, once it has taken what every node counted as sent.
        stopped = [p for p in nodes if p.poll() is None]  # still running at the end
        hung = stop_all(nodes[:1], GRACE_S, idle=spin)
        hung += stop_all(nodes[1:], GRACE_S, idle=spin)
        missing_finals = _await_final_reports(monitor, node_names, spin)
        recording = None
        if rec is not None:
            recording = _drain_recorder(monitor, spin)
            hung += stop_all([rec], 2 * GRACE_S, idle=spin)
        for s, h in old.items():
            signal.signal(s, h)
        monitor.poll()
        summary = monitor.summary(values, last_step)
        executor.shutdown()  # type: ignore[attr-defined]
        monitor.close()
        rclpy.try_shutdown(context=context)
        realtime.release()  # the runner's SCHED_FIFO, if it took it
    _report_hung(hung, logs)
    # Lost (the verdict's, not a failure of the runner): the process whose exit ended the
    # run (above), and a restarted one that was not brought back: gone again at the end,
    # or one of its nodes without a final report (it never rejoined to the end).
    for p in nodes:
        if not restarts.get(p.name) or p.name in {x["process"] for x in lost}:
            continue
        if p not in stopped or not all(monitor.has_final_report(n) for n in p.name.split("+")):
            lost.append(_lost(p, restarts, monitor.last_step))
    lost_names = {x["process"] for x in lost}
    bad = [p for p in nodes + ([rec] if rec else []) if p.returncode not in (0, None)]
    teardown = _failed_teardowns(bad, stopped, monitor, logs)
    bad = [p for p in bad if p not in teardown and p.name not in lost_names]
    if bad and not failure:
        failure = ", ".join(f"{p.name} exited with {p.returncode}" for p in bad)
    rejoined = {
        name.rsplit("/", 1)[-1]: int(kv["joined_at_step"])
        for name, kv in monitor.diagnostics.items()
        if kv.get("joined_late", "0") != "0"
    }
    summary.update(
        mode="lockstep" if args.lockstep else "real time",
        compose=args.compose,
        preset=args.preset,
        scenario=ran_scenario(args),  # on a rig: the rig's, not the host's --scenario
        controller=args.controller,
        nodes=node_lines(monitor.diagnostics),
        exit_codes={p.name: p.returncode for p in nodes + ([rec] if rec else [])},
        restarts=restarts,
        teardown_exit_codes={p.name: p.returncode for p in teardown},
        rejoined_at_step=rejoined,
        lost_nodes=lost,
        bag=args.bag,
        dt=dt,
        **args.dds.summary(),
    )
    if args.rig:
        summary["rig"] = args.rig
        summary["lifecycle"] = (
            {"node": "plant", "failed": refused.transition, "reason": refused.reason}
            if refused is not None
            else {"node": "plant", "state": "active" if active else "not brought up"}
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
    if recording is not None:
        if missing_finals:
            # What those nodes sent is not known: the bag cannot be checked against it.
            recording["sent_unknown_for"] = missing_finals
            # A node that died without its final report took the samples its writers
            # still held for a lagging recorder with it: that loss is the node's, said
            # apart (the verdict names the lost node), not the recorder's.
            dead = {
                key[len("sent:") :]
                for name, kv in monitor.diagnostics.items()
                if name.rsplit("/", 1)[-1] in missing_finals
                for key in kv
                if key.startswith("sent:")
            }
            with_node = {t: n for t, n in recording["lost"].items() if t in dead}
            if with_node:
                recording["lost_with_lost_nodes"] = with_node
                recording["lost"] = {
                    t: n for t, n in recording["lost"].items() if t not in with_node
                }
        summary["recording"] = recording
        _store_recording(Path(args.bag), recording)
        if recording["lost"] and not failure:
            failure = "the bag lost messages: " + ", ".join(
                f"{t} {n} of {recording['sent'][t]}" for t, n in recording["lost"].items()
            )
    if summary.get("monitor_missed_states"):
        print(
            f"msbs run: the runner's monitor missed {summary['monitor_missed_states']} of "
            f"the plant's states; the metrics cover the {summary['steps']} it saw",
            file=sys.stderr,
        )
    if rec is not None and provenance is not None:
        _stamp_bag(args, provenance)
    limit = None if args.lockstep else float(args.late_limit)
    failures = judge(summary, 100.0 if limit is None else limit)
    code = exit_code(bool(failure), bool(stop), failures)
    if refused is not None and not stop:
        code = EXIT_REFUSED  # the bridge refused to start: as parameters refused at start-up
    summary.update(
        verdict=verdict_record(failures, limit),
        failure=failure or failure_text(failures) or None,
        exit_code=code,
        chosen=getattr(args, "chosen", None),
    )
    if rec is not None:
        _store_run(Path(args.bag), summary)
    if args.json:
        print(json.dumps(summary))
    else:
        print_summary(summary)
    if failure:
        print(f"msbs run: {failure}", file=sys.stderr)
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


def _report_hung(hung: list[NodeProcess], logs: Path | None, lines: int = 40) -> None:
    """Say which processes ignored SIGINT and SIGTERM and were killed, with the end of
    each one's log: the thread stacks it printed on STACKS_SIGNAL (msbs.runtime.stacks)."""
    for p in hung:
        where = "its stacks are above"
        tail = ""
        if logs is not None:
            path = logs / f"{p.name}.log"
            where = f"the end of {path.resolve()}"
            try:
                tail = "".join(path.read_text(errors="replace").splitlines(True)[-lines:])
            except OSError as exc:
                tail = f"(cannot read it: {exc})\n"
        print(
            f"msbs run: {p.name} did not stop on SIGINT or SIGTERM and was killed; "
            f"where its threads were, {where}:\n{tail}",
            file=sys.stderr,
        )


def _failed_teardowns(
    bad: list[NodeProcess], stopped: list[NodeProcess], monitor: Monitor, logs: Path | None
) -> list[NodeProcess]:
    """The loop processes of `bad` (a nonzero exit) that ran until they were stopped and
    whose every node sent its final report: they failed after they had given the run
    everything (a middleware teardown that hung, msbs.runtime.stacks), so the run's results
    are complete. Each is said on stderr and in the summary, and does not fail the run."""
    out = []
    for p in bad:
        if p not in stopped or not all(monitor.has_final_report(n) for n in p.name.split("+")):
            continue
        out.append(p)
        log = "" if logs is None else f" (its log: {(logs / f'{p.name}.log').resolve()})"
        print(
            f"msbs run: {p.name} exited with {p.returncode} after its final report: its "
            f"teardown failed or hung{log}; the run's results are complete",
            file=sys.stderr,
        )
    return out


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
) -> str:
    """A process that exited: with --respawn a loop process other than the plant's is
    started again (as launch's respawn does) and rejoins; otherwise it is lost (appended
    to `lost`, at the plant's `step`: the run ends and fails its verdict). The recorder
    exiting is the runner's failure (the text returned)."""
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
        print(
            f"msbs run: {p.name} exited with {p.returncode}; starting it again "
            f"(restart {restarts[p.name]})",
            file=sys.stderr,
        )
        p.start()
    if rec is not None and rec.poll() is not None:
        return f"recorder exited with {rec.returncode}"
    return ""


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
