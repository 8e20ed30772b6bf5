"""A loop process: the executor choice, real-time set-up (msbs_core.realtime) and the
spin loop of one node (`main_for`) or several composed ones (`spin_nodes`)."""

from __future__ import annotations

import gc
import os
import signal
import sys
import time
from collections.abc import Callable, Iterable

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from msbs_core import realtime
from msbs_core.timing import Ticker
from msbs_core.params import ParamError

# Publishers keep enough history that a RELIABLE recorder that stalls for ~2 s at 2 kHz
from msbs_graph.loop_node import LoopNode

# ------------------------------------------------------------------------------ process

def make_executor(kind: str, context: object, log: Callable[[str], None] | None = None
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
        except Exception as exc:  # noqa: BLE001 - any failure means: use the fallback
            if log is not None:
                log(f"EventsExecutor unavailable ({exc}); using SingleThreadedExecutor")
    return SingleThreadedExecutor(context=context)


def configure_process(nodes: list[LoopNode]) -> None:
    """Scheduling, memory locking and CPU idle latency for the process, from its nodes'
    `thread_priority` (the highest), `lock_memory` (any) and `cpu_dma_latency` (the
    lowest set); a refusal is a warning, not a failure, so the same command runs on a
    laptop and on the rig."""
    log = nodes[0].get_logger()
    priority = max(int(n.values["thread_priority"]) for n in nodes)  # type: ignore[call-overload]
    if any(bool(n.values["lock_memory"]) for n in nodes):
        why = realtime.lock_memory()
        if why:
            log.warning(why)
    asked = [int(n.values["cpu_dma_latency"]) for n in nodes]  # type: ignore[call-overload]
    latency = min((us for us in asked if us >= 0), default=-1)
    held = "system"
    if latency >= 0:
        why = realtime.hold_cpu_latency(latency)
        if why:
            log.warning(why)
        else:
            held = f"{latency} us"
    if priority:
        # Every thread at one priority: between processes the middleware's listener
        # threads are on the loop's path too (a hop waits for them), and below the other
        # processes' executor threads they lost 10-25 points of commands in time.
        why = realtime.set_fifo_priority(priority)
        if why:
            log.warning(f"{why}: running with normal scheduling")
    policy, prio = realtime.scheduling()
    text = f"{policy} {prio}" if prio else policy
    for n in nodes:
        n.scheduling = text
        n.cpu_latency = held


def main_for(node_class: type[LoopNode], args: list[str] | None = None) -> int:
    """Run one node in its own process (see spin_nodes)."""
    return spin_nodes((node_class,), args)


def spin_nodes(node_classes: Iterable[type[LoopNode]], args: list[str] | None = None
               ) -> int:
    """Run nodes on one executor in this process until Ctrl-C/SIGTERM; exit 0 without a
    traceback, 2 with a one-line message when their parameters are refused at start-up
    (in a constructor, or later through LoopNode.refuse when a peer's report completes
    the whole-loop check).

    Several nodes in one process (a composed graph) exchange messages inside one DDS
    participant, without a process hop; each still has its own name, parameters,
    services and diagnostics. The signals only set a flag, so the nodes can still log
    their final counts while the context is valid (rclpy's own handlers would shut the
    context down first). The loop spins with spin_once: EventsExecutor.spin() of rclpy
    7.1 never returns here and runs no timers, while spin_once serves the same events at
    the same rate.
    """
    rclpy.init(args=args if args is not None else sys.argv,
               signal_handler_options=SignalHandlerOptions.NO)
    stop: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        stop.append(signum)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    nodes: list[LoopNode] = []
    executor = None
    code = 0
    try:
        for cls in node_classes:
            nodes.append(cls())  # type: ignore[call-arg]
        kinds = {str(n.values["executor"]) for n in nodes}
        executor = make_executor("events" if kinds == {"events"} else "single",
                                 nodes[0].context, nodes[0].get_logger().warning)
        tickers: list[Ticker] = []
        for n in nodes:
            n.tickers = tickers
            executor.add_node(n)  # type: ignore[attr-defined]
        configure_process(nodes)
        # Everything built so far lives as long as the process: out of the collector's
        # sight, a full collection no longer walks rclpy, numpy and the nodes (ms-long
        # pauses in a 500 us loop). The loop itself allocates no reference cycles.
        gc.freeze()
        for n in nodes:
            # One line when the node is up (its signal handlers too): what a supervisor or
            # test waits for before it signals the process.
            n.get_logger().info(f"started ({'lockstep' if n.lockstep else 'real time'}, "
                                f"{type(executor).__name__}, scheduling {n.scheduling})")
        context = nodes[0].context
        spin_once = executor.spin_once  # type: ignore[attr-defined]
        while not stop and context.ok():
            timeout = 0.1
            if tickers:
                now = time.monotonic_ns()
                for t in tickers:
                    if t.active:
                        timeout = min(timeout, max(t.run_due(now), 0) * 1e-9)
                if not all(t.active for t in tickers):
                    tickers[:] = [t for t in tickers if t.active]
            spin_once(timeout_sec=timeout)
            refused = next((n for n in nodes if n.refusal), None)
            if refused is not None:
                print(f"{os.path.basename(sys.argv[0])}: {refused.get_name()}: "
                      f"{refused.refusal}", file=sys.stderr)
                code = 2
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ParamError as exc:
        print(f"{os.path.basename(sys.argv[0])}: {exc}", file=sys.stderr)
        code = 2
    finally:
        for n in nodes:
            n.close()
        if executor is not None:
            executor.shutdown()  # type: ignore[attr-defined]
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()
    return code
