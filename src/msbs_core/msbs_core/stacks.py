"""Where a process hangs: on STACKS_SIGNAL it prints every thread's Python stack to
stderr and goes on running.

Every msbs process registers it (msbs_graph.process.spin_nodes, the recorder); a runner
sends it to a process that ignored SIGINT and SIGTERM, just before SIGKILL
(msbs_bringup.processes.stop_all), so the node's log says where it was stuck. It uses
faulthandler, not a Python signal handler: a main thread stuck in C (a middleware call,
an executor's shutdown) never runs a Python handler, while faulthandler writes from the
signal itself.

Pure Python (no rclpy): the runner's process helpers import it.
"""

from __future__ import annotations

import faulthandler
import signal
import sys

__all__ = ["STACKS_SIGNAL", "report_stacks_on_signal"]

STACKS_SIGNAL = signal.SIGUSR1


def report_stacks_on_signal() -> None:
    """From now on STACKS_SIGNAL prints every thread's stack to stderr."""
    faulthandler.register(STACKS_SIGNAL, file=sys.stderr, all_threads=True)
