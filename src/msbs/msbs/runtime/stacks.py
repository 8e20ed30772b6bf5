"""Where a process hangs: on STACKS_SIGNAL it prints every thread's Python stack to
stderr and goes on running; past a teardown limit it prints them and exits.

Every msbs process registers it (msbs_graph.process.spin_nodes, the recorder); a runner
sends it to a process that ignored SIGINT and SIGTERM, just before SIGKILL
(msbs_bringup.processes.stop_all), so the node's log says where it was stuck. It uses
faulthandler, not a Python signal handler: a main thread stuck in C (a middleware call,
an executor's shutdown) never runs a Python handler, while faulthandler writes from the
signal itself.

A process whose work is done (its nodes' final reports sent and acknowledged) still
tears the middleware down: executor, nodes, context, then the interpreter and the DDS
library's own destructors. That can hang (a CI run saw a balance stuck there until the
runner killed it), and nobody is owed anything any more, so `exit_if_stuck` bounds it:
faulthandler's own thread (C, no GIL needed) prints the stacks and ends the process
with exit code 1 (EXIT_STUCK). `msbs run` takes any non-zero exit after a process's
final reports for a failed teardown, not a failed run (msbs_bringup.run_graph).

Pure Python (no rclpy): the runner's process helpers import it.
"""

from __future__ import annotations

import faulthandler
import signal
import sys

__all__ = [
    "EXIT_STUCK",
    "STACKS_SIGNAL",
    "TEARDOWN_LIMIT_S",
    "exit_if_stuck",
    "report_stacks_on_signal",
]

STACKS_SIGNAL = signal.SIGUSR1
# Seconds a finished process gets for its teardown: 0.35-0.4 s measured for a loop node on
# a quiet machine; a start-up took 10-81 s under load 47 (BENCHMARKS.md), so a wide margin.
TEARDOWN_LIMIT_S = 10.0
EXIT_STUCK = 1  # faulthandler's exit code (fixed)


def report_stacks_on_signal() -> None:
    """From now on STACKS_SIGNAL prints every thread's stack to stderr."""
    faulthandler.register(STACKS_SIGNAL, file=sys.stderr, all_threads=True)


def exit_if_stuck(seconds: float = TEARDOWN_LIMIT_S) -> None:
    """If the process still runs `seconds` from now, print every thread's stack to stderr
    and exit with EXIT_STUCK; never cancelled, so it covers the interpreter's exit too."""
    if seconds <= 0:
        raise ValueError(f"exit_if_stuck: seconds must be positive, got {seconds}")
    faulthandler.dump_traceback_later(seconds, exit=True, file=sys.stderr)
