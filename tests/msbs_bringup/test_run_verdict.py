"""`msbs run`'s verdict and exit code on real runs of the graph (lockstep: no timing in
them): a clean run passes (exit 0) and its bag gives `msbs report` the same verdict; a
node killed mid-run without --respawn fails the run's verdict (exit 3, named), where it
used to be reported as the runner's failure (exit 1)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from msbs_bringup.run_graph import RUN_FILE
from msbs_report.verdict import EXIT_FAILED, EXIT_OK

pytestmark = pytest.mark.slow

# A loaded machine can stall a step past the plant's 0.5 s lockstep timeout (a resend).
LOCKSTEP = ("--lockstep", "--set", "lockstep_timeout=60", "--quiet", "--json")


def start(cwd: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "msbs_bringup.cli", "run", *LOCKSTEP, *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def finish(proc: subprocess.Popen[str], timeout: float = 600.0) -> tuple[int, dict[str, Any], str]:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        raise AssertionError(f"msbs run did not finish within {timeout} s: {err[-2000:]}") from None
    return proc.returncode, json.loads(out) if out.strip() else {}, err


def test_a_clean_lockstep_run_passes_and_its_bag_says_the_same(tmp_path: Path) -> None:
    path = tmp_path / "bag"
    code, s, err = finish(
        start(tmp_path, "--controller", "pid", "--duration", "0.5", "--bag", str(path))
    )
    assert code == EXIT_OK, err[-3000:]
    assert s["exit_code"] == EXIT_OK and s["failure"] is None and s["lost_nodes"] == []
    assert s["verdict"] == {"status": "ok", "failures": [], "late_commands_limit_pct": None}
    # The one line saying what was chosen: lockstep keeps one process per node.
    assert s["compose"] == "none" and s["chosen"]["settings"] == {}
    assert "msbs run: lockstep, --compose none, normal scheduling" in err
    # The guard's keys, when the plant sends them, are in the summary (run_summary.KEEP).
    assert "step" in s["nodes"]["plant"] and "late_commands" in s["nodes"]["plant"]
    stored = json.loads((path / RUN_FILE).read_text())
    assert stored["verdict"] == s["verdict"] and stored["nodes"] == s["nodes"]
    report = subprocess.run(
        [sys.executable, "-m", "msbs_bringup.cli", "report", str(path), "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert report.returncode == 0, report.stderr
    assert f"verdict: bag: ok (from {RUN_FILE})" in report.stdout
    assert json.loads((tmp_path / "metrics.json").read_text())["bag"]["verdict"]["status"] == "ok"


def _children(pid: int) -> dict[int, str]:
    """The runner's child processes: pid -> command line."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            if ppid == pid:
                out[int(d.name)] = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, ValueError, IndexError):
            continue
    return out


def _wait_for(predicate: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def test_a_node_killed_mid_run_fails_the_verdict_naming_it(tmp_path: Path) -> None:
    proc = start(tmp_path, "--controller", "pid", "--duration", "4")
    plant_log = tmp_path / "log" / "msbs-run" / "plant.log"
    try:
        _wait_for(
            lambda: plant_log.exists() and "starting at step 0" in plant_log.read_text(),
            120.0,
            "the plant's step 0",
        )
        victims = [p for p, cmd in _children(proc.pid).items() if "/dfcf_controller " in cmd]
        assert len(victims) == 1, _children(proc.pid)
        os.kill(victims[0], signal.SIGKILL)
    finally:
        code, s, err = finish(proc)
    assert code == EXIT_FAILED, err[-3000:]
    assert s["exit_code"] == EXIT_FAILED and s["verdict"]["status"] == "failed"
    kinds = [f["kind"] for f in s["verdict"]["failures"]]
    assert kinds == ["node_lost"], s["verdict"]
    lost = s["lost_nodes"]
    assert [(x["process"], x["exit_code"]) for x in lost] == [("controller", -9)]
    text = s["verdict"]["failures"][0]["text"]
    assert text.startswith("controller exited with -9 at step ") and "not brought back" in text
    assert s["failure"] == text  # the summary names it
    assert f"msbs run: FAILED (node_lost): {text}" in err


def test_a_default_real_time_run_composes_the_loop_and_says_why(tmp_path: Path) -> None:
    """What `msbs run` starts without --compose or scheduling --set (a dry run: no
    timing), and that both still override."""
    from msbs_bringup import run_defaults

    def dry(*args: str) -> subprocess.CompletedProcess[str]:
        proc = subprocess.run(
            [sys.executable, "-m", "msbs_bringup.cli", "run", "--dry-run", *args],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=tmp_path,
        )
        assert proc.returncode == 0, proc.stderr
        return proc

    proc = dry()
    lines = proc.stdout.splitlines()
    assert len(lines) == 2 and "loop_container --nodes plant,ccd_sensor," in lines[0]
    chosen = [ln for ln in proc.stderr.splitlines() if ln.startswith("msbs run: real time")]
    assert len(chosen) == 1 and "--compose all" in chosen[0], proc.stderr
    fifo_ok = run_defaults.probe_fifo() is None
    latency_ok = run_defaults.probe_latency() is None
    assert ("-p thread_priority:=80" in lines[0]) == fifo_ok, (lines[0], chosen)
    assert ("-p cpu_dma_latency:=0" in lines[0]) == latency_ok, (lines[0], chosen)
    given = dry("--compose", "none", "--set", "thread_priority=0", "--set", "cpu_dma_latency=-1")
    assert len(given.stdout.splitlines()) == 5  # a process per node
    assert "thread_priority:=80" not in given.stdout and "cpu_dma_latency:=0" not in given.stdout
