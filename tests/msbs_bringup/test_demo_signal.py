"""`msbs demo` stopped by SIGTERM stops the case runs it started (it used to die at once
and leave their graphs running, orphaned, loading the machine)."""

import os
import signal
import subprocess
import sys
from pathlib import Path

from conftest import wait_until


def _group(pgid: int) -> list[tuple[int, str]]:
    """(pid, command line) of every live process in process group `pgid`."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if fields[0] != "Z" and int(fields[2]) == pgid:
            out.append((int(d.name), cmd))
    return out


def test_sigterm_to_the_demo_stops_its_running_cases(tmp_path: Path) -> None:
    demo = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "msbs_bringup.cli",
            "demo",
            "--only",
            "fig4-pid-calm",
            "--out",
            str(tmp_path / "reports"),
            "--bags",
            str(tmp_path / "bags"),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:

        def case_running() -> bool:
            return any(" run " in cmd for pid, cmd in _group(demo.pid) if pid != demo.pid)

        assert wait_until(case_running, 300.0, 0.2), "the demo never started its case"
        demo.send_signal(signal.SIGTERM)  # the demo only, not its group
        demo.wait(timeout=300)
        # The demo waited for its case run to stop on the interrupt before it exited, so
        # none is left behind (the run stops its own nodes: tests/graph).
        assert not _group(demo.pid), _group(demo.pid)
        assert demo.returncode != 0
    finally:
        if demo.poll() is None:
            demo.kill()
        for pid, _cmd in _group(demo.pid):
            os.kill(pid, signal.SIGKILL)
