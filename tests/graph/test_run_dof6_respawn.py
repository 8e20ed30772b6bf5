"""`msbs run --dof 6 --lockstep --respawn` (msbs_bringup.run_dof6): a 6-DOF loop node other
than the plant that is killed mid-run is started again and rejoins through its
Sequencer's late-join rules (msbs.loop.lockstep), so the run completes and holds the rod,
its JSON saying `restarts` and `rejoined_at_step` as the one-axis run's summary does
(tests/graph/test_dependable_graph.py::test_a_killed_node_restarts_rejoins_and_the_run_completes);
and what --respawn is not offered with is refused, naming why.

Each run is a `msbs` process of its own: the runner claims its own DDS domain.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest
from conftest import unclean_exits
from realtime_run import MsbsRun, wait_for

from msbs_graph import middleware
from msbs_report.verdict import EXIT_OK, EXIT_REFUSED


def _msbs() -> str:
    exe = shutil.which("msbs")
    assert exe, "msbs is not on PATH (run the tests through scripts/in-env)"
    return exe


def _log(tmp_path: Path, node: str) -> str:
    """The node's log so far (the runner's node logs folder is made in TMPDIR)."""
    logs = list(tmp_path.glob(f"msbs-run-dof6-*/{node}.log"))
    assert len(logs) <= 1, logs
    return logs[0].read_text() if logs else ""


def _pid(run: MsbsRun, node: str, executable: str) -> int | None:
    """The pid of the process running `executable`, None while there is none."""
    try:
        return run.pid_of_member(node, executable)
    except AssertionError:  # none (it is being started again)
        return None


def _kill_mid_run(run: MsbsRun, tmp_path: Path, node: str, executable: str) -> None:
    """SIGKILL `executable` (node `node`) and wait until the runner has started it again
    and the new process has come up (its log says `started` a second time)."""
    pid = _pid(run, node, executable)
    assert pid is not None, f"no {executable} running"
    os.kill(pid, signal.SIGKILL)
    wait_for(lambda: _pid(run, node, executable) not in (None, pid), 120.0, f"{node} again")
    wait_for(lambda: _log(tmp_path, node).count("]: started (") >= 2, 120.0, f"{node} up")


_ID = "DDS participant id "


@pytest.mark.slow
def test_killed_sixdof_estimator_and_controller_restart_rejoin_and_the_run_holds(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("TMPDIR", str(tmp_path))  # the node logs' folder: _log reads it
    # 4000 steps: 8-100 s of wall time here in lockstep, each restart a few seconds more. At
    # 2000 a quiet machine (500 steps/s) finished the run 0.5 s after the estimator's rejoin,
    # before the controller's kill.
    argv = ["--lockstep", "--respawn", "--compose", "none", "--duration", "2.0", "--json"]
    run = MsbsRun([_msbs(), "run", "--dof", "6", *argv], tmp_path)
    try:
        wait_for(lambda: "starting at step 0" in _log(tmp_path, "plant"), 180.0, "step 0")
        # Mid-run, not at steps 0-1 (a node killed there starts again at step 0).
        started = time.monotonic()
        wait_for(lambda: time.monotonic() - started > 1.5, 5.0, "1.5 s into the run")
        _kill_mid_run(run, tmp_path, "disturbance_estimator", "sixdof_estimator")
        # The loop moves again without the old estimator (the plant says so), then the
        # controller goes.
        wait_for(lambda: "running again at step" in _log(tmp_path, "plant"), 120.0, "rejoin")
        assert run.proc.poll() is None, "the run ended before the controller's kill"
        _kill_mid_run(run, tmp_path, "controller", "sixdof_controller")
    finally:
        run.finish(900.0)
    code, out, err = run.code, run.out, run.err
    assert code == EXIT_OK, err[-6000:]
    graph = out["graph"]
    print(f"restarts {graph['restarts']}, rejoined {graph['rejoined_at_step']}")
    print(f"{graph['steps']} steps in {graph['wall_s']:.1f} s")
    assert graph["restarts"] == {"disturbance_estimator": 1, "controller": 1}
    at = graph["rejoined_at_step"]
    assert set(at) == {"disturbance_estimator", "controller"}, at
    assert 0 < at["disturbance_estimator"] < at["controller"] < 4000, at
    assert "rejoined" in graph["note"] and "no longer equals msbs sim" in err
    # Each process started again has a participant id of its own (msbs_graph.middleware).
    first = middleware.FIRST_RESPAWN_ID
    again = "exited with -9; starting it again (restart 1, " + _ID
    assert f"disturbance_estimator {again}{first})" in err
    assert f"controller {again}{first + 1})" in err
    assert graph["steps"] == 4000 and out["lost"] is None and out["held_in_gap"], out
    assert unclean_exits(graph) == {}, graph


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (("--respawn", "--compose", "all"), "--respawn with --compose all: the four nodes"),
        (("--lockstep", "--live", "0"), "--live 0: expected a TCP port 1-65535"),
    ],
)
def test_sixdof_respawn_refusals_name_why(argv: tuple[str, ...], says: str) -> None:
    ran = subprocess.run(
        [_msbs(), "run", "--dof", "6", "--duration", "0.2", *argv],
        capture_output=True,
        text=True,
        timeout=120.0,
        check=False,
    )
    assert ran.returncode == EXIT_REFUSED, (ran.returncode, ran.stderr[-2000:])
    assert says in ran.stderr, ran.stderr[-2000:]
