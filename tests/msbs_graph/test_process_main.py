"""msbs_graph.process.main_for as the one process main of a node that is not a loop
node (the recorder's and the live view's): it runs on a SingleThreadedExecutor, ends
the process when it asks to (stop_requested) with its exit code, is closed before it is
destroyed, and a refused start-up (ParamError or one of `start_errors`) is one line and
exit 2. Each case is a process of its own (spin_nodes initialises rclpy and the signals).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from typing import Any

import pytest

_MEMBER = """
import sys
from msbs.params import ParamError
from msbs_graph.process import main_for
from msbs_graph.shutdown import ProcessMember

mode = sys.argv[1]


class StartError(Exception):
    pass


class Member(ProcessMember):
    def __init__(self) -> None:
        super().__init__("member")
        if mode == "param":
            raise ParamError("k_x: value is out of range")
        if mode == "start":
            raise StartError("the output exists already")
        if mode == "stop":
            self.create_timer(0.2, self.give_up)

    def give_up(self) -> None:
        self.stop_requested = True

    def close(self) -> None:
        self.get_logger().info("closed before destroyed")

    def exit_code(self) -> int:
        return 1 if mode == "stop" else 0


sys.exit(main_for(Member, ["member", *sys.argv[2:]], start_errors=(StartError,)))
"""


def _run(open_dir: str, mode: str) -> subprocess.Popen[str]:
    env = {
        **os.environ,
        "ROS_LOG_DIR": open_dir,
        "ROS_HOME": open_dir,
        "PYTHONUNBUFFERED": "1",
        "RCUTILS_LOGGING_BUFFERED_STREAM": "0",
    }
    return subprocess.Popen(
        [sys.executable, "-c", _MEMBER, mode],
        env=env,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        cwd=open_dir,
    )


def _finish(proc: subprocess.Popen[str], timeout: float = 120.0) -> str:
    try:
        out, _ = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return out


def test_a_member_that_asks_to_stop_ends_the_process_with_its_exit_code(tmp_path: Any) -> None:
    proc = _run(str(tmp_path), "stop")
    out = _finish(proc)
    assert "started (monitor, SingleThreadedExecutor, scheduling other)" in out, out
    assert "closed before destroyed" in out
    assert proc.returncode == 1, out


def test_a_member_stopped_by_sigterm_closes_and_exits_0(tmp_path: Any) -> None:
    from conftest import wait_for_line

    proc = _run(str(tmp_path), "run")
    try:
        out = wait_for_line(proc, "started (")
        proc.send_signal(signal.SIGTERM)
    except BaseException:
        proc.kill()
        raise
    out += _finish(proc)
    assert proc.returncode == 0, out
    assert "closed before destroyed" in out


@pytest.mark.parametrize(
    ("mode", "line"),
    [("param", "k_x: value is out of range"), ("start", "the output exists already")],
)
def test_a_refused_start_up_is_one_line_and_exit_2(tmp_path: Any, mode: str, line: str) -> None:
    proc = _run(str(tmp_path), mode)
    out = _finish(proc)
    assert proc.returncode == 2, out
    # One line: the program's name (`-c` here), then the reason.
    assert f"-c: {line}" in out.splitlines(), out
    assert "Traceback" not in out and "closed before destroyed" not in out
