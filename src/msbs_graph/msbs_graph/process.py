"""The one process main of every msbs node executable: the executor choice, real-time
set-up (msbs.runtime.realtime) and the spin loop of one node (`main_for`) or several
composed ones (`spin_nodes`): the loop nodes, the recorder and the live view alike."""

from __future__ import annotations

import gc
import os
import signal
import sys
import time
from collections.abc import Callable, Iterable
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from msbs.params import ParamError
from msbs.runtime import realtime
from msbs.runtime.stacks import exit_if_stuck, report_stacks_on_signal
from msbs.runtime.timing import Ticker
from msbs_graph import local_bus, middleware
from msbs_graph.loop_node import LoopNode
from msbs_graph.rclpy_typed import logger_of
from msbs_graph.shutdown import ProcessMember

# What a lockstep node asks for only when given explicitly (realtime_settings).
LOCKSTEP_ASKS_ONLY = ("thread_priority", "cpu_dma_latency")

# ------------------------------------------------------------------------------ process


def make_executor(
    kind: str, context: Context | None, log: Callable[[str], object] | None = None
) -> object:
    """EventsExecutor where it works (~16x the throughput here), else SingleThreaded.

    rclpy 7.1's EventsExecutor ignores callback groups and cannot run async callbacks; the
    msbs nodes use neither, so it serves them; `executor: single` is the fallback and the
    benchmark baseline, and an EventsExecutor that fails to build falls back with a note.
    """
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor

            return EventsExecutor(context=context)
        except Exception as exc:  # any failure to build it means: use the fallback
            if log is not None:
                log(f"EventsExecutor unavailable ({exc}); using SingleThreadedExecutor")
    return SingleThreadedExecutor(context=context)


def realtime_settings(node: LoopNode) -> tuple[int, int]:
    """(thread_priority, cpu_dma_latency) that `node` asks its process for.

    Real time: its parameters, by default SCHED_FIFO 80 and cpu_dma_latency 0, as
    ros2_control's controller_manager asks for its update thread. Lockstep: only what was
    given explicitly (-p, a params file, parameter_overrides), else neither: a lockstep
    graph is not paced by a clock but runs as fast as the CPUs let it, and under
    SCHED_FIFO it would take up to 95 % of every CPU (the kernel's RT throttling) from
    everything else on the machine, its own recorder and the runner's monitor included;
    its results do not depend on scheduling anyway."""
    v, given = node.values, node.params.given
    priority, latency = int(v["thread_priority"]), int(v["cpu_dma_latency"])
    if node.lockstep:
        priority = priority if LOCKSTEP_ASKS_ONLY[0] in given else 0
        latency = latency if LOCKSTEP_ASKS_ONLY[1] in given else -1
    return priority, latency


def configure_process(nodes: list[LoopNode]) -> None:
    """Scheduling, memory locking and CPU idle latency for the process, from its nodes'
    `thread_priority` (the highest), `lock_memory` (any) and `cpu_dma_latency` (the
    lowest set; see realtime_settings). What the machine refuses is one warning naming
    the missing privileges, never a failure, so the same command runs on a laptop and on
    the rig; spin_nodes gives everything back when it ends (realtime.release)."""
    log = logger_of(nodes[0])
    asked = [realtime_settings(n) for n in nodes]
    priority = max(p for p, _us in asked)
    refused: list[str] = []
    if any(bool(n.values["lock_memory"]) for n in nodes):
        why = realtime.lock_memory()
        if why:
            refused.append(why)
    latency = min((us for _p, us in asked if us >= 0), default=-1)
    held = "system"
    if latency >= 0:
        why = realtime.hold_cpu_latency(latency)
        if why:
            refused.append(why)
        else:
            held = f"{latency} us"
    if priority:
        # Every thread at one priority: between processes the middleware's listener
        # threads are on the loop's path too (a hop waits for them), and below the other
        # processes' executor threads they lost 10-25 points of commands in time.
        why = realtime.set_fifo_priority(priority)
        if why:
            refused.append(f"{why}: running with normal scheduling")
    if refused:
        log.warning(
            "real-time settings refused: "
            + "; ".join(refused)
            + " (thread_priority:=0 cpu_dma_latency:=-1 runs without asking)"
        )
    policy, prio = realtime.scheduling()
    text = f"{policy} {prio}" if prio else policy
    for n in nodes:
        n.scheduling = text
        n.cpu_latency = held


# A process member's class: every one defaults its node name (Node's own __init__
# requires one), so it is built without arguments.
MemberClass = Callable[[], ProcessMember]


def main_for(
    node_class: MemberClass,
    args: list[str] | None = None,
    start_errors: tuple[type[Exception], ...] = (),
) -> int:
    """The process main of every msbs node executable: run one node in its own process
    (see spin_nodes). `start_errors`: what else its constructor raises for a refused
    start-up (besides ParamError), a one-line message and exit 2 too."""
    return spin_nodes((node_class,), args, start_errors)


def spin_nodes(
    node_classes: Iterable[MemberClass],
    args: list[str] | None = None,
    start_errors: tuple[type[Exception], ...] = (),
) -> int:
    """Run nodes on one executor in this process until Ctrl-C/SIGTERM or a node's
    `stop_requested`; exit with the nodes' `exit_code()` (0 for a loop node) without a
    traceback, 2 with a one-line message when their parameters are refused at start-up
    (in a constructor: ParamError or one of `start_errors`, or later through
    LoopNode.refuse when a peer's report completes the whole-loop check).

    Several nodes in one process (a composed graph) exchange messages inside one DDS
    participant, without a process hop; each still has its own name, parameters,
    services and diagnostics. The signals only set a flag, so the nodes can still log
    their final counts while the context is valid (rclpy's own handlers would shut the
    context down first). The loop spins with spin_once: EventsExecutor.spin() of rclpy
    7.1 never returns here and runs no timers, while spin_once serves the same events at
    the same rate. The loop nodes set the process up for real time (configure_process);
    a node that is not a loop node (the recorder, the live view) runs on a
    SingleThreadedExecutor at whatever scheduling the loop nodes ask for, if any.
    """
    classes = tuple(node_classes)
    # A stopped reader must not block a loop node's publish (middleware's docstring).
    off_shared_memory = not all(getattr(c, "SHARED_MEMORY", True) for c in classes)
    kept = middleware.without_shared_memory() if off_shared_memory else None
    if kept is not None:
        _shared_memory_kept(kept)
    middleware.use_profile()
    rclpy.init(
        args=args if args is not None else sys.argv, signal_handler_options=SignalHandlerOptions.NO
    )
    stop: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        stop.append(signum)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    report_stacks_on_signal()
    nodes: list[ProcessMember] = []
    executor = None
    code = 0
    tickers: list[Ticker] = []
    refused: tuple[type[Exception], ...] = (ParamError, *start_errors)
    try:
        # Nodes built from here on run their periodic callbacks as Tickers of this loop,
        # from their constructors on (LoopNode.periodic).
        LoopNode.process_tickers = tickers
        LoopNode.refused = False
        for cls in classes:
            nodes.append(cls())
        if off_shared_memory and kept is None and middleware.maps_shared_memory():
            _shared_memory_kept("Fast DDS did not take the setup: its profile refused?")
        executor = _start(nodes, tickers)
        code = _spin(nodes, executor, tickers, stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except refused as exc:
        print(f"{os.path.basename(sys.argv[0])}: {exc}", file=sys.stderr)
        code = 2
    finally:
        LoopNode.process_tickers = None
        code = _finish(nodes, executor, code)
    return code


def _shared_memory_kept(why: str) -> None:
    """Say on stderr that this loop process kept Fast DDS shared memory, and why."""
    print(
        f"{os.path.basename(sys.argv[0])}: Fast DDS shared memory kept ({why}): a stopped "
        "reader can block this process's publishing (docs/graph.md, \"No shared memory in "
        "the loop's processes\")",
        file=sys.stderr,
    )


def _start(nodes: list[ProcessMember], tickers: list[Ticker]) -> Any:
    """The executor with every node on it, the process configured, one line per node."""
    loop = [n for n in nodes if isinstance(n, LoopNode)]
    kinds = {str(n.values["executor"]) for n in loop}
    executor: Any = make_executor(
        "events" if len(loop) == len(nodes) and kinds == {"events"} else "single",
        nodes[0].context,
        logger_of(nodes[0]).warning,
    )
    for n in nodes:
        if isinstance(n, LoopNode):
            n.tickers = tickers
        executor.add_node(n)
    if loop:
        configure_process(loop)
    # Everything built so far lives as long as the process: out of the collector's
    # sight, a full collection no longer walks rclpy, numpy and the nodes (ms-long
    # pauses in a 500 us loop). The loop itself allocates no reference cycles.
    gc.freeze()
    for n in nodes:
        # One line when the node is up (its signal handlers too): what a supervisor or
        # test waits for before it signals the process.
        if isinstance(n, LoopNode):
            mode, scheduling = ("lockstep" if n.lockstep else "real time"), n.scheduling
        else:
            policy, prio = realtime.scheduling()
            mode, scheduling = "monitor", f"{policy} {prio}" if prio else policy
        logger_of(n).info(f"started ({mode}, {type(executor).__name__}, scheduling {scheduling})")
    return executor


def _spin(nodes: list[ProcessMember], executor: Any, tickers: list[Ticker], stop: list[int]) -> int:
    """Spin until a signal, a node's stop request or a refusal (then 2)."""
    context = nodes[0].context
    spin_once = executor.spin_once
    # Nodes that may end the process themselves (a recorder whose bag failed): looked at
    # once a cycle, and a loop process has none.
    stoppers = [n for n in nodes if not isinstance(n, LoopNode)]
    while not stop and context.ok():
        timeout = 0.1
        if tickers:
            now = time.monotonic_ns()
            for t in tickers:
                if t.active:
                    timeout = min(timeout, max(t.run_due(now), 0) * 1e-9)
            if not all(t.active for t in tickers):
                tickers[:] = [t for t in tickers if t.active]
        # In-process deliveries (msbs_graph.local_bus; a no-op unless loop_container turned
        # it on): what the tickers published, then what the executed callbacks did.
        local_bus.drain()
        spin_once(timeout_sec=timeout)
        local_bus.drain()
        if stoppers and any(n.stop_requested for n in stoppers):
            return 0
        if not LoopNode.refused:  # a flag, not a search of the nodes every cycle
            continue
        refused = next((n for n in nodes if isinstance(n, LoopNode) and n.refusal), None)
        if refused is not None:
            print(
                f"{os.path.basename(sys.argv[0])}: {refused.get_name()}: {refused.refusal}",
                file=sys.stderr,
            )
            return 2
    return 0


def _finish(nodes: list[ProcessMember], executor: Any, code: int) -> int:
    """Close every node (its last words), release the process, tear down; the exit code."""
    for n in nodes:
        n.close()
    # The loop trace's final batch, after anything the nodes published as they closed.
    local_bus.close()
    # The nodes' final reports are out and acknowledged: only the middleware's teardown
    # is left, and it can hang (msbs.runtime.stacks says what bounds it, and why).
    exit_if_stuck()
    # Normal stop, Ctrl-C, SIGTERM or an exception out of a callback alike: the
    # scheduling and the PM QoS request go back now (the kernel would at exit).
    released = realtime.release()
    if released and nodes:
        logger_of(nodes[0]).info(f"released {', '.join(released)}")
    if executor is not None:
        executor.shutdown()
    for n in nodes:
        n.destroy_node()
        code = code or n.exit_code()
    rclpy.try_shutdown()
    return code
