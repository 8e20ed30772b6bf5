"""Real-time scheduling (msbs_core.realtime), the loop-latency histogram, the receive
time of a polled input, the `thread_priority` / `lock_memory` node parameters and the
controller watchdog that must not fire on a timer event racing a sample.

Every change of scheduling or memory locking that can really happen runs in a child
process: the pytest process keeps normal scheduling and unlocked memory.
"""

from __future__ import annotations

import errno
import json
import math
import os
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

import rclpy  # noqa: F401 - the node tests need it; a missing rclpy fails, never skips

import msbs_graph as graph  # noqa: E402

from rclpy.parameter import Parameter

from msbs_core import topics
from msbs_core import realtime, timing  # noqa: E402
from msbs_core.params import ParamError  # noqa: E402

PRIORITY = 10


def run_child(code: str, timeout: float = 60.0) -> dict[str, Any]:
    """Run `code` in a fresh interpreter (same environment); it prints one JSON line."""
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(code)],
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


# A prologue for the children: a second thread that waits, and the policy of every thread.
_THREADS = """
import json, os, threading
from msbs_plant import realtime

release = threading.Event()
worker = threading.Thread(target=release.wait, daemon=True)
worker.start()

def policies():
    out = {}
    for t in os.listdir("/proc/self/task"):
        tid = int(t)
        out[t] = [os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority]
    return out

def in_new_thread(fn):
    box = []
    t = threading.Thread(target=lambda: box.append(fn()))
    t.start()
    t.join()
    return box[0]
"""


# ------------------------------------------------------------------ set_fifo_priority

@pytest.mark.parametrize("priority", [0, -1, 100, 1000])
def test_set_fifo_priority_refuses_a_priority_outside_1_to_99(priority: int) -> None:
    before = os.sched_getscheduler(0)
    with pytest.raises(ValueError, match=rf"{priority}.*1\.\.99"):
        realtime.set_fifo_priority(priority)
    assert os.sched_getscheduler(0) == before  # nothing was tried


def test_set_fifo_priority_puts_every_thread_under_fifo_or_none() -> None:
    r = run_child(_THREADS + f"""
before = policies()
why = realtime.set_fifo_priority({PRIORITY})
after = policies()
later = in_new_thread(realtime.scheduling)  # a thread started afterwards
print(json.dumps({{"why": why, "before": before, "after": after, "later": later,
                  "main": realtime.scheduling()}}))
""")
    before, after = r["before"], r["after"]
    assert len(after) >= 2  # the main thread and the worker at least
    assert all(p == [os.SCHED_OTHER, 0] for p in before.values()), before
    if r["why"] is None:  # root, CAP_SYS_NICE or an rtprio limit (this machine: root)
        assert all(p == [os.SCHED_FIFO, PRIORITY] for p in after.values()), after
        assert r["main"] == ["fifo", PRIORITY]
        assert r["later"] == ["fifo", PRIORITY]  # inherited by threads started later
    else:  # refused: said why, and not one thread changed
        assert "SCHED_FIFO" in r["why"] and str(PRIORITY) in r["why"]
        assert after == before
        assert r["main"] == ["other", 0] and r["later"] == ["other", 0]


def test_a_refusal_by_the_kernel_is_reported_and_changes_nothing() -> None:
    # An unprivileged user without an rtprio limit: what a laptop gives (also as root here).
    r = run_child(_THREADS + """
import resource
resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
resource.setrlimit(resource.RLIMIT_MEMLOCK, (0, 0))
if os.geteuid() == 0:  # root keeps CAP_SYS_NICE: become nobody (imports are done)
    os.setgroups([])
    os.setgid(65534)
    os.setuid(65534)
before = policies()
why = realtime.set_fifo_priority(10)
after = policies()
print(json.dumps({"why": why, "before": before, "after": after,
                  "lock": realtime.lock_memory(),
                  "vmlck": [l for l in open("/proc/self/status") if l.startswith("VmLck")]}))
""")
    why = r["why"]
    assert why is not None and "SCHED_FIFO" in why and "refused" in why
    assert "priority 10" in why and "not permitted" in why.lower()
    assert r["after"] == r["before"]
    assert all(p == [os.SCHED_OTHER, 0] for p in r["after"].values())
    assert r["lock"] is not None and "mlockall refused" in r["lock"]
    assert r["vmlck"][0].split()[1] == "0"


def test_a_refusal_on_a_later_thread_rolls_the_earlier_ones_back() -> None:
    # The first thread really gets SCHED_FIFO (or is refused, if the machine refuses it),
    # the second one is refused: all or nothing, the first is back to SCHED_OTHER.
    r = run_child(_THREADS + f"""
import errno
real = os.sched_setscheduler
calls = []

def flaky(tid, policy, param):
    calls.append([tid, policy, param.sched_priority])
    if policy == os.SCHED_FIFO and len({{c[0] for c in calls}}) == 2:
        raise PermissionError(errno.EPERM, "Operation not permitted")
    return real(tid, policy, param)

tids = sorted(int(t) for t in os.listdir("/proc/self/task"))
before = policies()
os.sched_setscheduler = flaky
why = realtime.set_fifo_priority({PRIORITY})
os.sched_setscheduler = real
print(json.dumps({{"why": why, "calls": calls, "tids": tids, "before": before,
                  "after": policies()}}))
""")
    why, calls, tids = r["why"], r["calls"], r["tids"]
    assert why is not None and "SCHED_FIFO" in why and "Operation not permitted" in why
    assert r["after"] == r["before"]  # nothing of the process's scheduling changed
    assert all(p == [os.SCHED_OTHER, 0] for p in r["after"].values())
    fifo = [c for c in calls if c[1] == os.SCHED_FIFO]
    assert fifo[0] == [tids[0], os.SCHED_FIFO, PRIORITY]
    if len(fifo) == 2:  # the first one was granted: it alone is put back, once
        assert fifo[1] == [tids[1], os.SCHED_FIFO, PRIORITY]
        assert calls[2:] == [[tids[0], os.SCHED_OTHER, 0]]
    else:  # the machine refused the very first thread: nothing to undo
        assert calls == fifo


def test_a_thread_that_ends_meanwhile_is_skipped(monkeypatch: pytest.MonkeyPatch) -> None:
    # A fake kernel: the pytest process's own scheduling is never touched.
    release = threading.Event()
    worker = threading.Thread(target=release.wait, daemon=True)
    worker.start()
    try:
        tids = sorted(int(t) for t in os.listdir("/proc/self/task"))
        gone = tids[1]
        state: dict[int, tuple[int, int]] = {}

        def fake(tid: int, policy: int, param: Any) -> None:
            if tid == gone:
                raise ProcessLookupError(errno.ESRCH, "No such process")
            state[tid] = (policy, param.sched_priority)

        monkeypatch.setattr(os, "sched_setscheduler", fake)
        assert realtime.set_fifo_priority(42) is None
    finally:
        release.set()
        worker.join()
    assert gone not in state
    assert set(state) == set(tids) - {gone}
    assert all(v == (os.SCHED_FIFO, 42) for v in state.values())


def test_a_refusal_reports_why_and_restores_every_thread(
        monkeypatch: pytest.MonkeyPatch) -> None:
    release = threading.Event()
    workers = [threading.Thread(target=release.wait, daemon=True) for _ in range(3)]
    for w in workers:
        w.start()
    try:
        tids = sorted(int(t) for t in os.listdir("/proc/self/task"))
        assert len(tids) >= 4
        refused = tids[2]
        state = {t: (os.SCHED_OTHER, 0) for t in tids}

        def fake(tid: int, policy: int, param: Any) -> None:
            if tid == refused and policy == os.SCHED_FIFO:
                raise PermissionError(errno.EPERM, "Operation not permitted")
            state[tid] = (policy, param.sched_priority)

        monkeypatch.setattr(os, "sched_setscheduler", fake)
        why = realtime.set_fifo_priority(99)
    finally:
        release.set()
        for w in workers:
            w.join()
    assert why is not None
    assert "SCHED_FIFO priority 99 refused (Operation not permitted)" in why
    assert "CAP_SYS_NICE" in why and "ulimit -r" in why
    assert all(v == (os.SCHED_OTHER, 0) for v in state.values()), state


# ------------------------------------------------------------ lock_memory, scheduling

def test_lock_memory_locks_or_says_why() -> None:
    r = run_child("""
import json
from msbs_plant import realtime
why = realtime.lock_memory()
vmlck = next(l for l in open("/proc/self/status") if l.startswith("VmLck"))
print(json.dumps({"why": why, "vmlck_kb": int(vmlck.split()[1])}))
""")
    if r["why"] is None:
        assert r["vmlck_kb"] > 0  # the process's pages are locked
    else:
        assert "mlockall refused" in r["why"] and r["vmlck_kb"] == 0


def test_scheduling_names_the_calling_thread_s_policy() -> None:
    assert realtime.scheduling() == ("other", 0)  # pytest keeps normal scheduling
    r = run_child("""
import json, os
from msbs_plant import realtime
out = {}
os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
out["batch"] = realtime.scheduling()
os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
out["idle"] = realtime.scheduling()
print(json.dumps(out))
""")
    assert r == {"batch": ["batch", 0], "idle": ["idle", 0]}


# ------------------------------------------------------------------------- Latency

L = timing.Latency


def _bin_of(ns: int) -> int:
    """The bin a latency goes to: FINE_NS bins up to FINE, then COARSE_NS bins, then the
    overflow bin (a reference for timing.Latency.add, written from its docstring)."""
    ns = max(ns, 0)
    if ns < L.FINE * L.FINE_NS:
        return ns // L.FINE_NS
    return min(L.FINE + (ns - L.FINE * L.FINE_NS) // L.COARSE_NS, L.BINS)


def _width_us(ns: float) -> float:
    return (L.FINE_NS if ns < L.FINE * L.FINE_NS else L.COARSE_NS) / 1e3


def _expected_us(values_ns: np.ndarray, q: float) -> float:
    """Upper edge of the bin holding the nearest-rank q-th percentile, capped at the
    maximum (the maximum itself beyond the last regular bin)."""
    v = int(np.percentile(values_ns, q, method="inverted_cdf"))
    top = float(values_ns.max()) / 1e3
    i = _bin_of(v)
    if i == L.BINS:
        return top
    edge = (i + 1) * L.FINE_NS if i < L.FINE else \
        L.FINE * L.FINE_NS + (i - L.FINE + 1) * L.COARSE_NS
    return min(edge / 1e3, top)


def test_latency_bins_are_10_us_up_to_5_ms_and_end_at_100_ms() -> None:
    # The resolution the docs promise for a 2 kHz loop's latencies.
    assert L.FINE_NS == 10_000 and L.FINE * L.FINE_NS == 5_000_000
    assert L.FINE * L.FINE_NS + L.COARSE * L.COARSE_NS == 100_000_000
    assert len(L().counts) == L.BINS + 1


def _random_latencies(kind: str, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if kind == "uniform":  # dense, all in the 10 us bins: 20000 over 5 ms
        return rng.integers(0, 5_000_000, 20_000)
    # Skewed like a loop latency: most around 300 us, a sparse tail to some 20 ms.
    values = np.concatenate([rng.normal(300e3, 60e3, 5000).clip(0),
                             rng.exponential(2e6, 300)]).astype(np.int64)
    rng.shuffle(values)
    return values


@pytest.mark.parametrize("kind", ["uniform", "skewed"])
@pytest.mark.parametrize("seed", [1, 2])
def test_latency_percentiles_match_numpy_within_one_bin(kind: str, seed: int) -> None:
    values = _random_latencies(kind, seed)
    lat = L()
    for v in values:
        lat.add(int(v))
    assert lat.n == len(values)
    ordered = np.sort(values)
    n = len(values)
    top = float(values.max()) / 1e3
    qs = (0.5, 1.0, 10.0, 25.0, 50.0, 75.0, 90.0, 99.0, 99.9)
    got_all = lat.percentiles_us(*qs)
    for q, got in zip(qs, got_all, strict=True):
        assert got == lat.percentile_us(q)
        ref = float(np.percentile(values, q)) / 1e3
        # numpy interpolates between neighbours, the histogram takes a sample (nearest
        # rank): they may differ by the spacing of the samples around that rank.
        h = (n - 1) * q / 100.0
        gap = float(ordered[min(math.ceil(h) + 1, n - 1)]
                    - ordered[max(math.floor(h) - 1, 0)]) / 1e3
        # The upper edge of the bin: never below the percentile, at most a bin above,
        # never above the maximum.
        assert ref - gap <= got <= ref + _width_us(ref * 1e3) + gap, (q, got, ref, gap)
        assert got <= top
        if kind == "uniform":  # within one 10 us bin of numpy
            assert ref - 1.0 <= got <= ref + 10.0 + 1.0, (q, got, ref)
        assert got == pytest.approx(_expected_us(values, q), abs=1e-9), q
    assert lat.max_ns == int(values.max())  # the max is exact, not binned
    f = lat.fields("loop")
    assert f["loop_max_us"] == values.max() / 1e3
    assert f["loop_p50_us"] == lat.percentile_us(50.0)
    assert f["loop_p99_us"] == lat.percentile_us(99.0)
    assert f["loop_samples"] == len(values)


def test_latency_percentiles_are_upper_bin_edges_capped_at_the_max() -> None:
    lat = L()
    for ns in (0, 9_999):  # both in the first bin
        lat.add(ns)
    assert lat.percentile_us(50.0) == 9.999  # the bin's edge, 10 us, is above the max
    lat.add(10_000)  # the second bin starts at exactly 10 us
    lat.add(30_000)
    assert lat.percentile_us(50.0) == 10.0  # 2 of 4 in the first bin
    assert lat.percentile_us(75.0) == 20.0
    assert lat.percentile_us(100.0) == 30.0 == lat.fields("x")["x_max_us"]
    lat = L()
    for ns in (7_500_000, 7_600_000, 50_000_000):  # 1 ms bins beyond 5 ms
        lat.add(ns)
    assert lat.percentile_us(50.0) == 8_000.0
    assert lat.percentile_us(99.0) == 50_000.0


def test_negative_latencies_count_as_zero() -> None:
    lat = L()
    lat.add(-5_000)  # clocks of two processes a few us apart
    lat.add(-10**9)
    lat.add(25_000)
    assert lat.n == 3 and lat.max_ns == 25_000 and lat.counts[0] == 2
    assert lat.percentile_us(50.0) == 10.0  # the first bin
    assert lat.percentile_us(99.0) == 25.0
    lat = L()
    lat.add(-1)
    assert lat.max_ns == 0 and lat.fields("a")["a_max_us"] == 0.0
    assert lat.percentile_us(50.0) == 0.0


def test_latencies_beyond_100_ms_report_the_max() -> None:
    lat = L()
    lat.add(100_000_000 - 1)  # the last regular bin, 99 .. 100 ms
    lat.add(100_000_000 - 1)
    lat.add(99_000_000)
    assert lat.counts[L.BINS - 1] == 3 and lat.counts[L.BINS] == 0
    lat.add(100_000_000)  # the first overflow
    assert lat.counts[L.BINS] == 1
    assert lat.percentile_us(50.0) == 100_000.0
    lat = L()
    for _ in range(90):
        lat.add(1_000_000)  # 1 ms
    for ns in (150_000_000, 400_000_000) * 5:  # 10 in the overflow bin
        lat.add(ns)
    assert lat.counts[L.BINS] == 10
    assert lat.percentile_us(50.0) == 1_010.0
    assert lat.percentile_us(90.0) == 1_010.0
    assert lat.percentile_us(95.0) == 400_000.0  # overflow: the max, not a bin edge
    assert lat.percentile_us(99.0) == 400_000.0
    f = lat.fields("s")
    assert f["s_p99_us"] == 400_000.0 and f["s_max_us"] == 400_000.0 and f["s_samples"] == 100


def test_no_samples_gives_nan() -> None:
    lat = L()
    assert math.isnan(lat.percentile_us(50.0))
    f = lat.fields("sample_to_command")
    assert list(f) == ["sample_to_command_p50_us", "sample_to_command_p99_us",
                       "sample_to_command_max_us", "sample_to_command_samples"]
    assert math.isnan(f["sample_to_command_p50_us"])
    assert math.isnan(f["sample_to_command_p99_us"])
    assert math.isnan(f["sample_to_command_max_us"])
    assert f["sample_to_command_samples"] == 0


# ---------------------------------------------------------------- Polled.received_ns

def test_polled_take_records_when_dds_received_the_message(
        make_node: Callable[..., Any]) -> None:
    from msbs_interfaces.msg import PositionMeasurement

    topic = "/msbs_test/polled_received"
    pub = make_node("polled_pub").create_publisher(PositionMeasurement, topic,
                                                   graph.publisher_qos())
    polled = graph.Polled(make_node("polled_sub"), PositionMeasurement, topic,
                          graph.input_qos(lockstep=False))
    assert polled.received_ns == 0 and polled.take() is None and polled.received_ns == 0
    deadline = time.monotonic() + 10.0
    while pub.get_subscription_count() < 1 or polled.get_publisher_count() < 1:
        assert time.monotonic() < deadline, "publisher and Polled did not match"
        time.sleep(0.01)

    def send_and_take(k: int) -> tuple[Any, int, int]:
        msg = PositionMeasurement()
        msg.sample_index = k
        t0 = time.time_ns()
        pub.publish(msg)
        end = time.monotonic() + 5.0
        while (got := polled.take()) is None:
            assert time.monotonic() < end, f"message {k} never arrived"
            time.sleep(0.0005)
        return got, t0, time.time_ns()

    got, t0, t1 = send_and_take(1)
    assert got.sample_index == 1
    assert t0 <= polled.received_ns <= t1  # the system clock, as the stamps
    first = polled.received_ns
    assert polled.take() is None and polled.received_ns == first  # nothing new: kept
    time.sleep(0.002)
    got, t0, t1 = send_and_take(2)
    assert got.sample_index == 2 and t0 <= polled.received_ns <= t1
    assert polled.received_ns - first >= 2_000_000


# -------------------------------------------------- thread_priority and lock_memory

def _loop_node_classes() -> dict[str, type]:
    from msbs_bringup.run_cmd import node_classes
    from msbs_rig.bridge_node import BridgeNode

    return {**node_classes(), "hardware_bridge": BridgeNode}


@pytest.mark.parametrize("name", ["plant", "ccd_sensor", "disturbance_estimator",
                                  "controller", "hardware_bridge"])
@pytest.mark.parametrize("param,value,kind", [
    ("thread_priority", 100, "range"), ("thread_priority", -1, "range"),
    ("thread_priority", 5.5, "type"), ("lock_memory", "yes", "type")])
def test_a_bad_thread_priority_or_lock_memory_is_refused_at_start_up(
        ros_context: Any, name: str, param: str, value: object, kind: str) -> None:
    cls = _loop_node_classes()[name]
    with pytest.raises(ParamError) as info:
        cls(context=ros_context, parameter_overrides=graph.overrides(
            {"preset": "paper-sim", param: value}))
    text = str(info.value)
    assert text.startswith(f"{param}:"), text
    if kind == "range":
        assert "out of range" in text and "[0, 99]" in text
    else:
        assert "wrong type" in text


@pytest.mark.parametrize("name", ["plant", "ccd_sensor", "disturbance_estimator",
                                  "controller"])
def test_thread_priority_and_lock_memory_are_read_only_and_reported(
        ros_context: Any, make_node: Callable[..., Any], spin_until: Callable[..., bool],
        name: str) -> None:
    from diagnostic_msgs.msg import DiagnosticArray

    cls = _loop_node_classes()[name]
    node = cls(context=ros_context, parameter_overrides=graph.overrides(
        {"preset": "paper-sim", "thread_priority": 0, "lock_memory": False}))
    try:
        assert node.values["thread_priority"] == 0 and node.values["lock_memory"] is False
        d = node.describe_parameter("thread_priority")
        assert d.read_only and d.integer_range[0].from_value == 0 \
            and d.integer_range[0].to_value == 99
        assert node.describe_parameter("lock_memory").read_only
        for p, v in (("thread_priority", 10), ("lock_memory", True)):
            r = node.set_parameters([Parameter(p, value=v)])[0]
            assert not r.successful and "read-only" in r.reason.lower(), (p, r.reason)
        assert node.values["thread_priority"] == 0 and node.values["lock_memory"] is False

        got: list[dict[str, str]] = []
        make_node("diag_listener").create_subscription(
            DiagnosticArray, topics.DIAGNOSTICS,
            lambda m: got.extend({kv.key: kv.value for kv in s.values}
                                 for s in m.status if s.name == name), 10)
        graph.configure_process([node])  # priority 0, no locking: nothing to change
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
        ros_context: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    from msbs_controller.controller_node import ControllerNode
    from msbs_estimator.estimator_node import EstimatorNode

    calls: list[tuple[str, object]] = []
    monkeypatch.setattr(realtime, "lock_memory", lambda: calls.append(("lock", None)))
    monkeypatch.setattr(realtime, "set_fifo_priority",
                        lambda p: calls.append(("fifo", p)))
    monkeypatch.setattr(realtime, "scheduling", lambda: ("fifo", 30))
    est = EstimatorNode(context=ros_context, parameter_overrides=graph.overrides(
        {"thread_priority": 10, "lock_memory": True}))
    ctl = ControllerNode(context=ros_context, parameter_overrides=graph.overrides(
        {"thread_priority": 30}))
    try:
        graph.configure_process([est, ctl])
        assert calls == [("lock", None), ("fifo", 30)]
        assert est.scheduling == ctl.scheduling == "fifo 30"

        # Refused: a warning naming the reason, and the nodes report normal scheduling.
        calls.clear()
        warnings: list[str] = []
        monkeypatch.setattr(realtime, "set_fifo_priority",
                            lambda p: f"SCHED_FIFO priority {p} refused (test)")
        monkeypatch.setattr(realtime, "lock_memory", lambda: "mlockall refused (test)")
        monkeypatch.setattr(realtime, "scheduling", lambda: ("other", 0))
        monkeypatch.setattr(est.get_logger(), "warning", warnings.append)
        graph.configure_process([est, ctl])
        assert warnings == ["mlockall refused (test)",
                            "SCHED_FIFO priority 30 refused (test): running with normal "
                            "scheduling"]
        assert est.scheduling == ctl.scheduling == "other"
    finally:
        est.destroy_node()
        ctl.destroy_node()


# --------------------------------------------------------- controller watchdog race

def test_a_watchdog_event_right_after_a_sample_sends_nothing(ros_context: Any) -> None:
    from msbs_controller.controller_node import ControllerNode
    from msbs_controller.dfcf import STATUS_OK, STATUS_STALE_INPUT
    from msbs_interfaces.msg import CoilCommand, CoilCurrent, PositionMeasurement
    from rclpy.node import Node

    # 10 periods of 10 ms = 0.1 s (the longest stale timeout): the own watchdog timer cannot fire
    # while the test runs a step (it is re-armed by every sample), so every watchdog event
    # below is the test calling _watch() itself, as the timer would.
    executor = graph.make_executor("events", ros_context)
    ctl = ControllerNode(context=ros_context, parameter_overrides=graph.overrides(
        {"preset": "paper-sim", "stale_timeout": 10.0, "control_period": 0.01}))
    feeder = Node("watchdog_feeder", context=ros_context)
    try:
        qos = graph.publisher_qos()
        pos_pub = feeder.create_publisher(PositionMeasurement, topics.POSITION, qos)
        cur_pub = feeder.create_publisher(CoilCurrent, topics.CURRENT, qos)
        commands: list[Any] = []
        feeder.create_subscription(CoilCommand, topics.COMMAND, commands.append,
                                   graph.input_qos(lockstep=True))
        executor.add_node(ctl)
        executor.add_node(feeder)

        def spin(predicate: Callable[[], bool], seconds: float) -> bool:
            end = time.monotonic() + seconds
            while not predicate():
                if time.monotonic() > end:
                    return False
                executor.spin_once(timeout_sec=0.005)
            return True

        assert spin(lambda: pos_pub.get_subscription_count() >= 1
                    and cur_pub.get_subscription_count() >= 1
                    and ctl.out.pub.get_subscription_count() >= 1, 10.0)

        def sample(k: int) -> Any:
            cur = CoilCurrent()
            cur.sample_index, cur.current, cur.valid = k, 0.0, True
            cur_pub.publish(cur)
            spin(lambda: False, 0.002)  # the controller takes the current with the position
            pos = PositionMeasurement()
            pos.sample_index, pos.position, pos.valid = k, 0.12, True
            pos.header.stamp.sec, pos.header.stamp.nanosec = divmod(time.time_ns(),
                                                                     1_000_000_000)
            pos_pub.publish(pos)
            assert spin(lambda: any(c.sample_index == k for c in commands), 10.0), \
                f"no command for sample {k}"
            return commands[-1]

        ctl._watch()  # before any sample: nothing to guard
        assert not spin(lambda: bool(commands), 0.05)

        c = sample(0)
        assert c.status == STATUS_OK and not c.safe_output and len(commands) == 1
        # A timer event that was queued just before the sample re-armed the watchdog:
        # well within stale_timeout periods of the sample, it must send nothing.
        ctl._watch()
        assert not spin(lambda: len(commands) > 1, 0.05), \
            f"the watchdog answered a fresh sample: {commands[1:]}"
        assert ctl.counts["stale_events"] == 0 and ctl.counts["safe_cycles"] == 0
        c = sample(1)
        ctl._watch()
        assert not spin(lambda: len(commands) > 2, 0.05)
        assert c.status == STATUS_OK and ctl.counts["stale_events"] == 0

        # The last sample is really stale_timeout periods old: the safe output for the
        # step answered last, repeated by each further event, counted as one stale event.
        ctl.y_rx_ns -= round(ctl.stale * ctl.dt * 1e9) + 1_000_000
        ctl._watch()
        assert spin(lambda: len(commands) > 2, 5.0)
        c = commands[2]
        assert c.safe_output and c.status == STATUS_STALE_INPUT and c.voltage == 0.0
        assert c.sample_index == 1 and ctl.counts["stale_events"] == 1
        ctl._watch()
        assert spin(lambda: len(commands) > 3, 5.0)
        assert commands[3].status == STATUS_STALE_INPUT and ctl.counts["stale_events"] == 1
        c = sample(2)  # samples return: control resumes on that sample
        assert c.status == STATUS_OK and not c.safe_output
        ctl._watch()
        assert not spin(lambda: len(commands) > 5, 0.05) and len(commands) == 5
    finally:
        for n in (ctl, feeder):
            executor.remove_node(n)
            n.destroy_node()
        executor.shutdown()



# ----------------------------------------------------------- cpu_dma_latency (PM QoS)

def test_hold_cpu_latency_writes_the_request_and_keeps_it_open(
        tmp_path: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    import struct

    monkeypatch.setattr(realtime, "_latency_fd", None)
    path = tmp_path / "cpu_dma_latency"
    path.write_bytes(b"")
    assert realtime.hold_cpu_latency(0, str(path)) is None
    first = realtime._latency_fd
    assert first is not None and os.fstat(first).st_size == 4
    assert struct.unpack("i", path.read_bytes()) == (0,)
    # A second request replaces the first: the old descriptor is closed, the new one held.
    assert realtime.hold_cpu_latency(25, str(path)) is None
    assert realtime._latency_fd not in (None, first)
    with pytest.raises(OSError):
        os.fstat(first)
    assert struct.unpack("i", path.read_bytes()[:4]) == (25,)
    os.close(realtime._latency_fd)  # type: ignore[arg-type]


def test_hold_cpu_latency_refusal_and_bad_value(tmp_path: Any,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(realtime, "_latency_fd", None)
    missing = tmp_path / "no" / "cpu_dma_latency"
    why = realtime.hold_cpu_latency(0, str(missing))
    assert why is not None and str(missing) in why and "unchanged" in why
    assert realtime._latency_fd is None
    with pytest.raises(ValueError, match="-1"):
        realtime.hold_cpu_latency(-1)


def test_configure_process_holds_the_lowest_cpu_latency_asked_for(
        ros_context: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    from msbs_controller.controller_node import ControllerNode
    from msbs_estimator.estimator_node import EstimatorNode

    held: list[int] = []
    monkeypatch.setattr(realtime, "hold_cpu_latency", lambda us: held.append(us))
    est = EstimatorNode(context=ros_context, parameter_overrides=graph.overrides(
        {"cpu_dma_latency": 50}))
    ctl = ControllerNode(context=ros_context, parameter_overrides=graph.overrides(
        {"cpu_dma_latency": 0}))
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
        assert warnings == ["refused (test)"] and est.cpu_latency == "system"
    finally:
        est.destroy_node()
        ctl.destroy_node()


def test_cpu_dma_latency_default_leaves_the_system_alone_and_range_is_checked(
        ros_context: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    from msbs_plant.ccd_node import CcdNode

    called: list[int] = []
    monkeypatch.setattr(realtime, "hold_cpu_latency", lambda us: called.append(us))
    node = CcdNode(context=ros_context)
    try:
        assert node.values["cpu_dma_latency"] == -1
        graph.configure_process([node])
        assert called == [] and node.cpu_latency == "system"
    finally:
        node.destroy_node()
    with pytest.raises(ParamError, match="cpu_dma_latency"):
        CcdNode(context=ros_context, parameter_overrides=graph.overrides(
            {"cpu_dma_latency": -2}))


# ------------------------------------------------------------- Ticker, LoopStats jitter

def test_ticker_runs_at_its_deadlines_keeps_the_phase_and_skips_missed_periods(
        monkeypatch: pytest.MonkeyPatch) -> None:
    clock = [1_000_000_000]
    monkeypatch.setattr(timing.time, "monotonic_ns", lambda: clock[0])
    ran: list[int] = []
    t = timing.Ticker(0.0005, lambda: ran.append(clock[0]))
    assert t.next_ns == 1_000_500_000
    assert t.run_due(clock[0]) == 500_000 and not ran  # not due: the ns left
    clock[0] = 1_000_500_010  # 10 ns late: runs, the next deadline keeps the phase
    assert t.run_due(clock[0]) == 499_990 and ran == [1_000_500_010]
    assert t.next_ns == 1_001_000_000
    clock[0] = 1_002_700_000  # overran 3 whole periods: one run, the phase kept
    left = t.run_due(clock[0])
    assert len(ran) == 2 and t.next_ns == 1_003_000_000 and left == 300_000
    t.cancel()
    assert not t.active


def test_loop_node_periodic_is_a_ticker_under_spin_nodes_else_a_ros_timer(
        ros_context: Any) -> None:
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


def test_loop_stats_jitter_is_the_distance_from_the_period(
        monkeypatch: pytest.MonkeyPatch) -> None:
    clock = [5_000_000_000]
    monkeypatch.setattr(timing.time, "monotonic_ns", lambda: clock[0])
    stats = timing.LoopStats(0.0005)
    for interval in (0, 500_000, 530_000, 470_000, 900_000):  # the first sets the start
        clock[0] += interval
        stats.cycle()
    assert stats.cycles == 5 and stats.misses == 1  # 900 us > 1.5 periods
    assert stats.jitter is not None and stats.jitter.n == 4
    assert stats.jitter.max_ns == 400_000
    f = stats.fields()
    assert f["jitter_max_us"] == 400.0 and f["jitter_p99_us"] == 400.0
    lockstep = timing.LoopStats(0.0005, deadlines=False)
    assert lockstep.jitter is None and "jitter_p99_us" not in lockstep.fields()
