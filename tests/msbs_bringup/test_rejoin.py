"""--respawn's rejoin watch (msbs_bringup.run_graph._check_rejoin): a process started again
whose loop does not move on from the step it was restarted at is killed (after printing
its stacks) so that the runner starts it once more; one whose loop moves is left alone."""

from __future__ import annotations

import os
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from msbs_bringup import run_graph
from msbs_bringup.processes import NodeProcess
from msbs_graph import middleware

NS = "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"


def _graph(proc: NodeProcess, last_step: int) -> Any:
    monitor = SimpleNamespace(
        last_step=last_step,
        diagnostics={
            "plant": {"step": "1111", "lockstep_timeouts": "9"},
            "disturbance_estimator": {"sample": "1109"},
            "controller": {"sample": "1110"},
        },
    )
    return SimpleNamespace(
        nodes=[proc],
        rejoining={proc.name: (time.monotonic(), 1111)},
        restarts={proc.name: 1},
        monitor=monitor,
        spin=time.sleep,
    )


# A process that runs but never answers, printing its stacks on STACKS_SIGNAL as every
# msbs node does (msbs.runtime.stacks).
HUNG = (
    "import sys, time; from msbs.runtime.stacks import report_stacks_on_signal; "
    "report_stacks_on_signal(); print('up', flush=True); time.sleep(600)"
)


@pytest.fixture
def sleeper(tmp_path: Path) -> Any:
    log = open(tmp_path / "node.log", "w")  # closed after the process ends
    proc = NodeProcess("disturbance_estimator", [sys.executable, "-c", HUNG], log)
    proc.start()
    deadline = time.monotonic() + 60.0
    while "up" not in (tmp_path / "node.log").read_text() and time.monotonic() < deadline:
        time.sleep(0.05)  # its stacks handler is in place
    yield proc
    proc.signal(9)
    assert proc.proc is not None
    proc.proc.wait(timeout=30)
    log.close()


def test_a_restarted_process_whose_loop_stays_put_is_killed_and_said(
    sleeper: NodeProcess,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
) -> None:
    monkeypatch.setattr(run_graph, "REJOIN_TIMEOUT_S", 0.2)
    g = _graph(sleeper, last_step=1111)
    run_graph._check_rejoin(g)
    assert sleeper.poll() is None and "disturbance_estimator" in g.rejoining  # not yet
    deadline = time.monotonic() + 30.0
    while sleeper.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
        run_graph._check_rejoin(g)
    assert sleeper.poll() is not None, "the process that did not rejoin still runs"
    assert sleeper.returncode == -9
    stacks = (tmp_path / "node.log").read_text()
    assert "time.sleep" in stacks or "File " in stacks, stacks  # where it was, for the log
    assert g.rejoining == {}  # _respawn starts it again and watches it anew
    err = capsys.readouterr().err
    assert "disturbance_estimator (restart 1) has not brought the loop back" in err
    # Where the loop stood, from the nodes' last reports.
    assert "plant at step 1111, 9 resends" in err
    assert "disturbance_estimator at sample 1109 (restarted 1)" in err


def test_a_restarted_process_whose_loop_moves_on_is_left_running(
    sleeper: NodeProcess, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(run_graph, "REJOIN_TIMEOUT_S", 0.2)
    g = _graph(sleeper, last_step=1112)  # the plant has stepped past the restart's step
    run_graph._check_rejoin(g)
    assert g.rejoining == {}
    g.rejoining[sleeper.name] = (time.monotonic() - 10.0, 1112)
    g.monitor.last_step = 1113
    run_graph._check_rejoin(g)  # past the timeout, but the loop moved: it rejoined
    assert sleeper.poll() is None and g.rejoining == {}


SAYS_PROFILE = "import os; print(os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE'), flush=True)"


def _respawned_profile(
    tmp_path: Path, restarts: dict[str, int], capsys: pytest.CaptureFixture[str]
) -> tuple[str, str]:
    """Run `_respawn` on an exited process that prints its Fast DDS profile file: that
    file, and what the runner said."""
    out = tmp_path / f"node{sum(restarts.values())}.log"
    with open(out, "w") as log:
        proc = NodeProcess("controller", [sys.executable, "-c", SAYS_PROFILE], log)
        plant = NodeProcess("plant", [sys.executable, "-c", "import time; time.sleep(600)"])
        plant.start()
        proc.start()
        assert proc.proc is not None and proc.proc.wait(timeout=60) == 0
        log.truncate(0)  # keep what the process started again prints
        log.seek(0)
        try:
            run_graph._respawn([plant, proc], None, True, restarts, [], 7, {})
            assert proc.proc.wait(timeout=60) == 0
        finally:
            plant.signal(9)
            assert plant.proc is not None
            plant.proc.wait(timeout=30)
    return out.read_text().strip(), capsys.readouterr().err


def test_a_process_started_again_gets_a_participant_id_no_process_of_the_run_had(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.delenv(middleware.PROFILE_ENV, raising=False)
    monkeypatch.delenv("RMW_IMPLEMENTATION", raising=False)
    middleware.use_profile()
    # The run's third restart (two of another node before it): participant id 18.
    profile, said = _respawned_profile(tmp_path, {"disturbance_estimator": 2}, capsys)
    assert Path(profile).parent == tmp_path / f"msbs-fastdds-{os.getuid()}"
    pid = ET.parse(profile).getroot().find(f".//{{{NS}}}participantID")
    assert pid is not None and pid.text == str(middleware.FIRST_RESPAWN_ID + 2)
    assert "controller exited with 0; starting it again (restart 1, DDS participant id 18)" in said
    # The 17th restart of a run: the ids are used up, Fast DDS picks (and the runner says so).
    profile, said = _respawned_profile(tmp_path, {"disturbance_estimator": 16}, capsys)
    assert profile == str(middleware.PROFILE)
    assert "(restart 1; the 16 fresh DDS participant ids are used up" in said


def test_a_bad_profile_leaves_the_restart_to_fast_dds_and_says_why(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "mine.xml"
    bad.write_text("<profiles>")  # the user's own profile, broken
    monkeypatch.setenv(middleware.PROFILE_ENV, str(bad))
    monkeypatch.delenv("RMW_IMPLEMENTATION", raising=False)
    profile, said = _respawned_profile(tmp_path, {}, capsys)
    assert profile == str(bad)  # started as before, in the runner's environment
    assert "(restart 1; no fresh DDS participant id for it: Fast DDS profile" in said
    assert "mine.xml: cannot be read" in said
