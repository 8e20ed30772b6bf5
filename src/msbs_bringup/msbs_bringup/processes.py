"""Start ROS executables as separate processes, as `ros2 run` does, stop them cleanly, and
say how those that did not stop cleanly ended (killed, or failed in their teardown)."""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO

from msbs.runtime.stacks import STACKS_SIGNAL

_PR_SET_PDEATHSIG = 1
# How long a hung process gets to print its stacks before SIGKILL.
STACKS_WAIT_S = 0.5


class RunError(RuntimeError):
    """An executable that cannot be found or started; the message says which and why."""


def executable(package: str, name: str) -> Path:
    """`<prefix>/lib/<package>/<name>` from the ament index, where `ros2 run` looks."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix = get_package_prefix(package)
    except PackageNotFoundError:
        raise RunError(
            f"package {package!r} is not installed (is install/setup.bash "
            "sourced? try scripts/in-env)"
        ) from None
    path = Path(prefix) / "lib" / package / name
    if not os.access(path, os.X_OK):
        raise RunError(
            f"{path} is missing: {package} has no executable {name!r} (rebuild with make build)"
        )
    return path


def _die_with_parent() -> None:
    # A runner killed without a chance to clean up must not leave 2 kHz nodes behind.
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


def _scheduling(priority: int) -> None:
    """In the child before exec: SCHED_FIFO at `priority` (1-99), or (0) normal
    scheduling, whatever the runner has (a runner under SCHED_FIFO, run_graph, must not
    pass it on: each node sets its own, and the balance keeps normal scheduling). A refusal
    leaves the child as it is: the runner asks only for what it found permitted."""
    try:
        if priority > 0:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        elif os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError:
        pass


class NodeProcess:
    """One executable in its own session (a terminal's Ctrl-C reaches the runner only, which
    then stops the nodes in order), dying with the runner, under normal scheduling or
    SCHED_FIFO at `priority` (its threads inherit it)."""

    def __init__(
        self, name: str, argv: list[str], output: IO[str] | None = None, priority: int = 0
    ) -> None:
        self.name = name
        self.argv = argv
        self.output = output
        self.priority = priority
        self.proc: subprocess.Popen[bytes] | None = None

    def _child_setup(self) -> None:
        _die_with_parent()
        _scheduling(self.priority)

    def start(self, env: Mapping[str, str] | None = None) -> None:
        """Start the executable, in `env` (default: the runner's environment); RunError
        naming it if it cannot be started."""
        try:
            self.proc = subprocess.Popen(
                self.argv,
                stdout=self.output,
                stderr=self.output,
                stdin=subprocess.DEVNULL,
                env=env,
                start_new_session=True,
                preexec_fn=self._child_setup,
            )
        except OSError as exc:
            raise RunError(f"cannot start {self.name} ({self.argv[0]}): {exc}") from None

    def poll(self) -> int | None:
        """Its exit code, or None while it runs (or before it was started)."""
        return None if self.proc is None else self.proc.poll()

    def signal(self, sig: int) -> None:
        """Send `sig` if it is still running."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)

    @property
    def returncode(self) -> int | None:
        """Its exit code once it has ended, else None."""
        return None if self.proc is None else self.proc.returncode


def stop_all(
    procs: list[NodeProcess], grace_s: float = 5.0, term_s: float = 3.0, idle: object = None
) -> list[NodeProcess]:
    """SIGINT, then SIGTERM after `grace_s`, then after `term_s` more STACKS_SIGNAL (an
    msbs process prints every thread's stack to its log) and SIGKILL; the processes that
    had to be killed.

    `idle(seconds)` is called while waiting (the runner keeps spinning its monitor so it
    receives the nodes' final diagnostics); by default the wait sleeps.
    """
    wait = idle if callable(idle) else time.sleep

    def wait_for(alive: list[NodeProcess], limit: float) -> None:
        deadline = time.monotonic() + limit
        while time.monotonic() < deadline and any(p.poll() is None for p in alive):
            wait(0.05)

    for sig, limit in ((signal.SIGINT, grace_s), (signal.SIGTERM, term_s)):
        alive = [p for p in procs if p.poll() is None]
        if not alive:
            return []
        for p in alive:
            p.signal(sig)
        wait_for(alive, limit)
    hung = [p for p in procs if p.poll() is None]
    if hung:
        for p in hung:
            p.signal(STACKS_SIGNAL)
        wait(STACKS_WAIT_S)  # faulthandler writes from a thread of its own, at once
        for p in hung:
            p.signal(signal.SIGKILL)
        wait_for(hung, 5.0)
    return hung


def failed_teardowns(
    bad: list[NodeProcess],
    stopped: list[NodeProcess],
    reported: Callable[[str], bool],
    logs: Path | None,
) -> list[NodeProcess]:
    """The loop processes of `bad` (a nonzero exit) that ran until they were stopped and
    whose every node sent its final report (`reported(node name)`; a process's name is its
    nodes' names joined by '+'): they failed after they had given the run everything (a
    middleware teardown that hung, msbs.runtime.stacks), so the run's results are
    complete. Each is said on stderr; the runner lists them and does not fail the run."""
    out = []
    for p in bad:
        if p not in stopped or not all(reported(n) for n in p.name.split("+")):
            continue
        out.append(p)
        log = "" if logs is None else f" (its log: {(logs / f'{p.name}.log').resolve()})"
        print(
            f"msbs run: {p.name} exited with {p.returncode} after its final report: its "
            f"teardown failed or hung{log}; the run's results are complete",
            file=sys.stderr,
        )
    return out


def report_hung(hung: list[NodeProcess], logs: Path | None, lines: int = 40) -> None:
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
