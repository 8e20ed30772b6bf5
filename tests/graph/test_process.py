"""Real-time set-up of a node process (msbs_graph.process, msbs_graph.parameters): the
`thread_priority`, `lock_memory` and `cpu_dma_latency` node parameters (checked at
start-up, read-only, reported), configure_process taking the highest priority and the
lowest latency asked for, and LoopNode.periodic as a Ticker under spin_nodes.

The scheduling calls themselves are replaced by fakes: the pytest process keeps normal
scheduling (tests/msbs/test_realtime.py runs the real ones in child processes). An
integration test: it builds every loop node (msbs_bringup.node_registry and the bridge).
"""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import pytest
import rclpy  # noqa: F401 - the node tests need it; a missing rclpy fails, never skips
from rclpy.parameter import Parameter

import msbs_graph as graph
from msbs import topics
from msbs.params import ParamError
from msbs.runtime import realtime, timing

# -------------------------------------------------- thread_priority and lock_memory


def _loop_node_classes() -> dict[str, type]:
    from msbs_bringup.node_registry import node_classes
    from msbs_rig.bridge_node import BridgeNode

    return {**node_classes(), "hardware_bridge": BridgeNode}


@pytest.mark.parametrize(
    "name", ["plant", "ccd_sensor", "disturbance_estimator", "controller", "hardware_bridge"]
)
@pytest.mark.parametrize(
    "param,value,kind",
    [
        ("thread_priority", 100, "range"),
        ("thread_priority", -1, "range"),
        ("thread_priority", 5.5, "type"),
        ("lock_memory", "yes", "type"),
    ],
)
def test_a_bad_thread_priority_or_lock_memory_is_refused_at_start_up(
    ros_context: Any, name: str, param: str, value: object, kind: str
) -> None:
    cls = _loop_node_classes()[name]
    with pytest.raises(ParamError) as info:
        cls(
            context=ros_context,
            parameter_overrides=graph.overrides({"preset": "paper-sim", param: value}),
        )
    text = str(info.value)
    assert text.startswith(f"{param}:"), text
    if kind == "range":
        assert "out of range" in text and "[0, 99]" in text
    else:
        assert "wrong type" in text


@pytest.mark.parametrize("name", ["plant", "ccd_sensor", "disturbance_estimator", "controller"])
def test_thread_priority_and_lock_memory_are_read_only_and_reported(
    ros_context: Any, make_node: Callable[..., Any], spin_until: Callable[..., bool], name: str
) -> None:
    from diagnostic_msgs.msg import DiagnosticArray

    cls = _loop_node_classes()[name]
    node = cls(
        context=ros_context,
        parameter_overrides=graph.overrides(
            {
                "preset": "paper-sim",
                "thread_priority": 0,
                "lock_memory": False,
                "cpu_dma_latency": -1,
            }
        ),
    )
    try:
        assert node.values["thread_priority"] == 0 and node.values["lock_memory"] is False
        d = node.describe_parameter("thread_priority")
        assert (
            d.read_only and d.integer_range[0].from_value == 0 and d.integer_range[0].to_value == 99
        )
        assert node.describe_parameter("lock_memory").read_only
        for p, v in (("thread_priority", 10), ("lock_memory", True)):
            r = node.set_parameters([Parameter(p, value=v)])[0]
            assert not r.successful and "read-only" in r.reason.lower(), (p, r.reason)
        assert node.values["thread_priority"] == 0 and node.values["lock_memory"] is False

        got: list[dict[str, str]] = []
        make_node("diag_listener").create_subscription(
            DiagnosticArray,
            topics.DIAGNOSTICS,
            lambda m: got.extend(
                {kv.key: kv.value for kv in s.values} for s in m.status if s.name == name
            ),
            10,
        )
        graph.configure_process([node])  # priority 0, no locking, no latency: nothing
        assert node.scheduling == "other"
        deadline = time.monotonic() + 10.0
        while not got:
            assert time.monotonic() < deadline, "no diagnostics"
            node._diagnose()
            spin_until(lambda: bool(got), 0.5)
        assert got[-1]["scheduling"] == "other"
        assert realtime.scheduling() == ("other", 0)  # the pytest process is untouched
    finally:
        node.destroy_node()


def test_configure_process_takes_the_highest_priority_and_any_lock_memory(
    ros_context: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    from msbs_controller.controller_node import ControllerNode
    from msbs_estimator.estimator_node import EstimatorNode

    calls: list[tuple[str, object]] = []
    monkeypatch.setattr(realtime, "lock_memory", lambda: calls.append(("lock", None)))
    monkeypatch.setattr(realtime, "set_fifo_priority", lambda p: calls.append(("fifo", p)))
    monkeypatch.setattr(realtime, "hold_cpu_latency", lambda us: calls.append(("dma", us)))
    monkeypatch.setattr(realtime, "scheduling", lambda: ("fifo", 30))
    est = EstimatorNode(
        context=ros_context,
        parameter_overrides=graph.overrides(
            {"thread_priority": 10, "lock_memory": True, "cpu_dma_latency": 0}
        ),
    )
    ctl = ControllerNode(
        context=ros_context, parameter_overrides=graph.overrides({"thread_priority": 30})
    )
    try:
        graph.configure_process([est, ctl])
        assert calls == [("lock", None), ("dma", 0), ("fifo", 30)]
        assert est.scheduling == ctl.scheduling == "fifo 30"

        # Refused: ONE warning with every reason, and the nodes report normal scheduling.
        calls.clear()
        warnings: list[str] = []
        monkeypatch.setattr(
            realtime, "set_fifo_priority", lambda p: f"SCHED_FIFO priority {p} refused (test)"
        )
        monkeypatch.setattr(realtime, "lock_memory", lambda: "mlockall refused (test)")
        monkeypatch.setattr(realtime, "hold_cpu_latency", lambda us: "latency refused (test)")
        monkeypatch.setattr(realtime, "scheduling", lambda: ("other", 0))
        monkeypatch.setattr(est.get_logger(), "warning", warnings.append)
        graph.configure_process([est, ctl])
        assert warnings == [
            "real-time settings refused: mlockall refused (test); latency "
            "refused (test); SCHED_FIFO priority 30 refused (test): running "
            "with normal scheduling (thread_priority:=0 cpu_dma_latency:=-1 "
            "runs without asking)"
        ]
        assert est.scheduling == ctl.scheduling == "other" and est.cpu_latency == "system"
    finally:
        est.destroy_node()
        ctl.destroy_node()


def test_configure_process_holds_the_lowest_cpu_latency_asked_for(
    ros_context: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    from msbs_controller.controller_node import ControllerNode
    from msbs_estimator.estimator_node import EstimatorNode

    held: list[int] = []
    monkeypatch.setattr(realtime, "hold_cpu_latency", lambda us: held.append(us))
    monkeypatch.setattr(realtime, "set_fifo_priority", lambda p: None)
    est = EstimatorNode(
        context=ros_context, parameter_overrides=graph.overrides({"cpu_dma_latency": 50})
    )
    ctl = ControllerNode(
        context=ros_context, parameter_overrides=graph.overrides({"cpu_dma_latency": 0})
    )
    try:
        graph.configure_process([est, ctl])
        assert held == [0] and est.cpu_latency == ctl.cpu_latency == "0 us"
        held.clear()
        graph.configure_process([est])
        assert held == [50] and est.cpu_latency == "50 us"
        warnings: list[str] = []
        monkeypatch.setattr(realtime, "hold_cpu_latency", lambda us: "refused (test)")
        monkeypatch.setattr(est.get_logger(), "warning", warnings.append)
        graph.configure_process([est])
        assert len(warnings) == 1 and "refused (test)" in warnings[0]
        assert est.cpu_latency == "system"
    finally:
        est.destroy_node()
        ctl.destroy_node()


@pytest.mark.parametrize(
    "lockstep,given,fifo,held",
    [
        (False, {}, [], []),  # off by default (docs/graph.md, Real-time scheduling)
        (False, {"thread_priority": 80, "cpu_dma_latency": 0}, [80], [0]),  # asked for
        (True, {}, [], []),  # lockstep: not paced, so not by default
        (True, {"thread_priority": 80}, [80], []),  # ... only what is given
        (True, {"cpu_dma_latency": 0}, [], [0]),
    ],
)
def test_real_time_settings_by_default_in_real_time_and_on_request_in_lockstep(
    ros_context: Any,
    monkeypatch: pytest.MonkeyPatch,
    lockstep: bool,
    given: dict[str, int],
    fifo: list[int],
    held: list[int],
) -> None:
    from msbs_plant.ccd_node import CcdNode

    asked: dict[str, list[int]] = {"fifo": [], "held": []}
    monkeypatch.setattr(realtime, "set_fifo_priority", lambda p: asked["fifo"].append(p))
    monkeypatch.setattr(realtime, "hold_cpu_latency", lambda us: asked["held"].append(us))
    node = CcdNode(
        context=ros_context, parameter_overrides=graph.overrides({"lockstep": lockstep, **given})
    )
    try:
        assert node.values["thread_priority"] == given.get("thread_priority", 0)
        assert node.values["cpu_dma_latency"] == given.get("cpu_dma_latency", -1)
        graph.configure_process([node])
        assert asked == {"fifo": fifo, "held": held}
        assert node.cpu_latency == (f"{held[0]} us" if held else "system")
    finally:
        node.destroy_node()


def test_refused_real_time_settings_are_one_warning_naming_the_privileges(
    ros_context: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A fake kernel that refuses both, as it does a user without the rights: the pytest
    # process's own scheduling and the CPUs' idle states are never touched.
    from msbs_plant.ccd_node import CcdNode

    def no_fifo(tid: int, policy: int, param: Any) -> None:
        raise PermissionError(errno.EPERM, "Operation not permitted")

    real_open = os.open

    def no_device(path: Any, *args: Any, **kw: Any) -> int:
        if str(path) == realtime.CPU_DMA_LATENCY:
            raise PermissionError(errno.EACCES, "Permission denied")
        return real_open(path, *args, **kw)

    monkeypatch.setattr(realtime.os, "sched_setscheduler", no_fifo)
    monkeypatch.setattr(realtime.os, "open", no_device)
    monkeypatch.setattr(realtime, "_fifo_before", [])
    monkeypatch.setattr(realtime, "_latency_fd", None)
    node = CcdNode(
        context=ros_context,
        parameter_overrides=graph.overrides({"thread_priority": 80, "cpu_dma_latency": 0}),
    )
    warnings: list[str] = []
    monkeypatch.setattr(node.get_logger(), "warning", warnings.append)
    try:
        graph.configure_process([node])
    finally:
        node.destroy_node()
    assert len(warnings) == 1, warnings
    text = warnings[0]
    for needed in (
        "SCHED_FIFO priority 80 refused (Operation not permitted",
        "CAP_SYS_NICE",
        "RLIMIT_RTPRIO of at least 80",
        "running with normal scheduling",
        "/dev/cpu_dma_latency cannot be opened (Permission denied",
        "write access",
        "thread_priority:=0 cpu_dma_latency:=-1",
    ):
        assert needed in text, (needed, text)
    assert node.scheduling == "other" and node.cpu_latency == "system"
    assert realtime.release() == []  # nothing was taken, nothing to give back


def test_cpu_dma_latency_range_is_checked(ros_context: Any) -> None:
    from msbs_plant.ccd_node import CcdNode

    with pytest.raises(ParamError, match="cpu_dma_latency"):
        CcdNode(context=ros_context, parameter_overrides=graph.overrides({"cpu_dma_latency": -2}))


def test_loop_node_periodic_is_a_ticker_under_spin_nodes_else_a_ros_timer(ros_context: Any) -> None:
    from msbs_plant.ccd_node import CcdNode

    node = CcdNode(context=ros_context)
    try:
        timer = node.periodic(0.001, lambda: None)
        assert not isinstance(timer, timing.Ticker) and hasattr(timer, "cancel")
        node.tickers = []
        ticker = node.periodic(0.001, lambda: None)
        assert isinstance(ticker, timing.Ticker) and node.tickers == [ticker]
        node.destroy_timer(timer)
    finally:
        node.destroy_node()


def test_nodes_built_by_spin_nodes_get_tickers_from_their_constructor(ros_context: Any) -> None:
    # spin_nodes sets LoopNode.process_tickers before it builds its nodes: a periodic
    # callback made in a constructor (the controller's watchdog) is a Ticker of its loop.
    from msbs_controller.controller_node import ControllerNode

    tickers: list[timing.Ticker] = []
    graph.LoopNode.process_tickers = tickers
    try:
        node = ControllerNode(context=ros_context)
    finally:
        graph.LoopNode.process_tickers = None
    try:
        assert node.tickers is tickers
        assert isinstance(node.watchdog, timing.Ticker) and tickers == [node.watchdog]
        assert node.watchdog.period_ns == round(node.stale * node.dt * 1e9)
    finally:
        node.destroy_node()
    outside = ControllerNode(context=ros_context)  # a test's own executor: a ROS timer
    try:
        assert outside.tickers is None and not isinstance(outside.watchdog, timing.Ticker)
    finally:
        outside.destroy_node()


# ----------------------------------------- a node process: refusal, release at any exit

# A node process as `ros2 run` starts one (real time, asking for FIFO 80 and cpu_dma_latency
# 0), made here so the
# test can take the rights away or point the PM QoS request at a pipe.
_NODE = """
import os, resource, sys
from msbs.runtime import realtime
from msbs_graph.process import spin_nodes
from msbs_plant.ccd_node import CcdNode

mode, device = sys.argv[1], sys.argv[2]
if device != "-":
    realtime.CPU_DMA_LATENCY = device
if mode == "no-rights":  # what a laptop user has: no rtprio limit, no root
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    os.setgroups([])
    os.setgid(65534)
    os.setuid(65534)


class Crashing(CcdNode):
    def __init__(self) -> None:
        super().__init__()
        self.create_timer(0.5, self.boom)

    def boom(self) -> None:
        raise RuntimeError("a bug in a callback")


sys.exit(spin_nodes([Crashing if mode == "crash" else CcdNode], ["ccd_sensor", *sys.argv[3:]]))
"""


@pytest.fixture
def open_dir() -> Any:
    """A directory anyone may write (pytest's tmp_path is 0700): the node's ROS log and
    working directory, even as nobody; removed afterwards."""
    import shutil
    import tempfile

    path = tempfile.mkdtemp(prefix="msbs-rt-test-")
    os.chmod(path, 0o777)
    yield path
    shutil.rmtree(path, ignore_errors=True)


def _start_node(logs: str, mode: str, device: str) -> subprocess.Popen[str]:
    env = {
        **os.environ,
        "ROS_LOG_DIR": logs,
        "ROS_HOME": logs,
        "PYTHONUNBUFFERED": "1",
        "RCUTILS_LOGGING_BUFFERED_STREAM": "0",
    }
    return subprocess.Popen(
        [
            sys.executable,
            "-c",
            _NODE,
            mode,
            device,
            "--ros-args",
            "-p",
            "thread_priority:=80",
            "-p",
            "cpu_dma_latency:=0",
        ],
        env=env,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        cwd=logs,
    )


def test_a_node_without_real_time_rights_warns_once_and_keeps_running(open_dir: str) -> None:
    from conftest import wait_for_line

    proc = _start_node(open_dir, "no-rights", "-")
    try:
        out = wait_for_line(proc, "started (")
        assert "scheduling other" in out  # refused: normal scheduling, and it runs on
        assert proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        rest, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    out += rest
    assert proc.returncode == 0, out
    assert "shutting down" in out
    warnings = [line for line in out.splitlines() if "[WARN]" in line]
    assert len(warnings) == 1, out
    for needed in (
        "real-time settings refused",
        "SCHED_FIFO priority 80 refused",
        "CAP_SYS_NICE",
        "RLIMIT_RTPRIO",
        "/dev/cpu_dma_latency cannot be opened",
        "write access",
    ):
        assert needed in warnings[0], (needed, warnings[0])
    assert "released" not in out  # nothing was taken


@pytest.mark.parametrize("end", ["sigterm", "crash", "sigkill"])
def test_the_pm_qos_request_is_released_however_the_node_ends(
    tmp_path: Any, open_dir: str, end: str
) -> None:
    # The request is the open file descriptor (a pipe stands in for /dev/cpu_dma_latency,
    # whose kernel side drops the request when that descriptor closes): the reader here
    # gets the 4-byte request, then end-of-file the moment the node's descriptor closes,
    # by its own release (SIGTERM, an exception out of a callback) or by the kernel
    # (SIGKILL: no code of the node runs).
    import select
    import struct

    device = tmp_path / "cpu_dma_latency"
    os.mkfifo(device)
    reader = os.open(device, os.O_RDONLY | os.O_NONBLOCK)
    proc = _start_node(open_dir, end, str(device))
    try:
        from conftest import wait_for_line

        out = wait_for_line(proc, "started (")
        got = b""
        deadline = time.monotonic() + 30.0
        while len(got) < 4:
            assert time.monotonic() < deadline, "the node wrote no request"
            select.select([reader], [], [], 1.0)
            got += os.read(reader, 4 - len(got))
        assert struct.unpack("i", got) == (0,)  # cpu_dma_latency 0 as asked
        if end == "sigterm":
            proc.send_signal(signal.SIGTERM)
        elif end == "sigkill":
            proc.kill()
        # crash: the node's own timer raises within 0.5 s
        eof = False
        deadline = time.monotonic() + 60.0
        while not eof:
            assert time.monotonic() < deadline, "the request was never released"
            if select.select([reader], [], [], 1.0)[0]:
                eof = os.read(reader, 16) == b""
        rest, _ = proc.communicate(timeout=60)
    finally:
        os.close(reader)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    out += rest
    if end == "sigterm":
        assert proc.returncode == 0, out
        assert "released cpu_dma_latency" in out
    elif end == "crash":
        assert proc.returncode != 0 and "a bug in a callback" in out, out
        assert "released cpu_dma_latency" in out
    else:
        assert proc.returncode == -signal.SIGKILL
