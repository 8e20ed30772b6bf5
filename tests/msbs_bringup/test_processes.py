"""msbs_bringup.processes.stop_all: a process that ignores SIGINT and SIGTERM is killed,
and first prints where its threads are (msbs.runtime.stacks), so a run's log says where a
node hung on its way out."""

from __future__ import annotations

import signal
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import wait_until

from msbs_bringup.processes import NodeProcess, stop_all

# A process that registers the stack report, ignores both stop signals and hangs in a
# function whose name the report must show.
HUNG = textwrap.dedent(
    """
    import signal, sys, time
    from msbs.runtime.stacks import report_stacks_on_signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    report_stacks_on_signal()
    def stuck_on_the_way_out():
        print("ready", flush=True)
        while True:
            time.sleep(1)
    stuck_on_the_way_out()
    """
)


def _start(tmp_path: Path, name: str, code: str) -> tuple[NodeProcess, Path]:
    log = tmp_path / f"{name}.log"
    p = NodeProcess(name, [sys.executable, "-c", code], open(log, "w"))
    p.start()
    assert wait_until(lambda: "ready" in log.read_text(), 60.0), log.read_text()
    return p, log


def test_a_process_that_ignores_the_stop_signals_prints_its_stacks_and_is_killed(
    tmp_path: Path,
) -> None:
    hung, log = _start(tmp_path, "hung", HUNG)
    polite, _ = _start(
        tmp_path, "polite", "print('ready', flush=True)\nimport time\ntime.sleep(600)"
    )
    started = time.monotonic()
    killed = stop_all([hung, polite], grace_s=0.5, term_s=0.5)
    assert killed == [hung]
    assert polite.returncode == -signal.SIGINT  # stopped by the first signal, not killed
    assert hung.returncode == -signal.SIGKILL
    text = log.read_text()
    assert "stuck_on_the_way_out" in text and "Current thread" in text, text
    assert time.monotonic() - started < 30.0


def test_processes_that_stop_are_not_reported() -> None:
    p = NodeProcess("quick", [sys.executable, "-c", "pass"])
    p.start()
    assert wait_until(lambda: p.poll() is not None, 60.0)
    assert stop_all([p], grace_s=0.5, term_s=0.5) == []
    assert p.returncode == 0


class _Ended:
    """A Popen stand-in that has ended with `returncode`."""

    def __init__(self, returncode: int) -> None:
        self.returncode = returncode

    def poll(self) -> int:
        return self.returncode


class _Monitor:
    def __init__(self, final: set[str]) -> None:
        self.final = final

    def has_final_report(self, node: str) -> bool:
        return node in self.final


def _ended(name: str, code: int) -> NodeProcess:
    p = NodeProcess(name, ["true"])
    p.proc = _Ended(code)  # type: ignore[assignment]
    return p


def test_only_a_process_that_failed_after_giving_the_run_everything_is_a_teardown_failure(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from msbs_bringup.processes import failed_teardowns

    balance = _ended("balance", 1)  # stopped, final report in: its teardown hung
    loop = _ended("disturbance_estimator+controller", -9)  # one member's report missing
    crashed = _ended("ccd_sensor", 1)  # exited before the stop: a failure of the run
    stopped = [balance, loop]
    monitor = _Monitor({"balance", "disturbance_estimator", "ccd_sensor"})
    out = failed_teardowns([balance, loop, crashed], stopped, monitor.has_final_report, None)
    assert out == [balance]
    err = capsys.readouterr().err
    assert "balance exited with 1 after its final report" in err and "ccd_sensor" not in err


def test_the_6dof_runners_fail_a_run_on_a_node_error_not_on_a_failed_teardown(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Both 6-DOF runners (lockstep and real time) take the one-axis runner's rule: a
    process that exited non-zero after it was stopped and after its nodes' final reports
    is listed in `teardown_exit_codes` and said, and does not fail the run; any other
    non-zero exit does (tests/graph/test_run_dof6.py makes the hang itself)."""
    from msbs_bringup.run_dof6 import EXIT_NODE_FAILED, _teardown_exit_codes
    from msbs_bringup.run_dof6_realtime import _exit_code
    from msbs_report.verdict import EXIT_OK

    plant, c1 = _ended("plant", 1), _ended("pose_sensor", -9)
    stopped = [plant, c1]
    monitor: Any = _Monitor({"plant"})  # the runner's _Monitor, as far as this reads it
    teardown = _teardown_exit_codes([plant, c1], stopped, monitor, Path("/nonexistent"))
    assert teardown == {"plant": 1}
    assert "plant exited with 1 after its final report" in capsys.readouterr().err
    graph = {"exit_codes": {"plant": 1, "pose_sensor": 0}, "teardown_exit_codes": teardown}
    assert _exit_code(None, [], graph) == EXIT_OK
    graph["exit_codes"]["pose_sensor"] = -9  # no final report: a failure of the run
    assert _exit_code(None, [], graph) == EXIT_NODE_FAILED
    assert "a node exited with an error: {'pose_sensor': -9}" in capsys.readouterr().err


def test_a_node_process_takes_the_scheduling_it_is_given_not_the_runners() -> None:
    """A runner under SCHED_FIFO (run_graph) starts its node processes under normal
    scheduling (each node sets its own), the recorder at the priority it is given; where
    SCHED_FIFO is not permitted every child keeps normal scheduling."""
    import os
    import tempfile
    import threading

    from msbs_bringup import run_defaults

    permitted = run_defaults.probe_fifo(20) is None
    code = "import os; print(os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)"
    got: dict[str, str] = {}

    def run() -> None:  # a thread of its own under SCHED_FIFO 20, as the runner is
        if permitted:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(20))
        for name, prio in (("node", 0), ("recorder", 10)):
            with tempfile.TemporaryFile("w+") as out:
                p = NodeProcess(name, [sys.executable, "-c", code], out, prio)
                p.start()
                assert p.proc is not None and p.proc.wait(timeout=60) == 0
                out.seek(0)
                got[name] = out.read().strip()

    t = threading.Thread(target=run)
    t.start()
    t.join()
    other, fifo = f"{os.SCHED_OTHER} 0", f"{os.SCHED_FIFO} 10"
    assert got == {"node": other, "recorder": fifo if permitted else other}
