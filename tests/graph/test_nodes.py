"""The node graph in one process (launch-free): lockstep equals the offline simulator,
run-time parameters, refusals, and the controller's safe output and e-stop.

The four nodes are built from the same settings as `msbs sim` (node_params.node_parameters)
on one EventsExecutor in the test's own Context (tests/conftest.py: isolated domain,
localhost-only discovery).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import rclpy  # noqa: F401 - the node graph needs it; a missing rclpy fails, never skips
import yaml
from rclpy.parameter import Parameter

import msbs_graph as graph
from msbs import topics
from msbs.analysis import metrics
from msbs.control.dfcf import (
    STATUS_ESTOP,
    STATUS_INVALID_INPUT,
    STATUS_OK,
    STATUS_STALE_INPUT,
)
from msbs.loop.simulator import settings, simulate
from msbs.params import PRESETS
from msbs_bringup.node_params import node_parameters
from msbs_bringup.node_registry import node_classes
from msbs_bringup.run_monitor import Monitor
from msbs_interfaces.msg import CoilCommand

DT = 0.0005


@pytest.fixture
def executor(ros_context: Any) -> Iterator[Any]:
    ex = graph.make_executor("events", ros_context)
    yield ex
    ex.shutdown()


class Graph:
    """The four loop nodes plus the runner's monitor on one executor."""

    def __init__(
        self, context: Any, executor: Any, values: dict[str, object], extra: dict[str, object]
    ) -> None:
        self.executor = executor
        self.values = values
        params = node_parameters(values, {"wait_for": "msbs_run_monitor", **extra})
        self.nodes = {
            name: cls(context=context, parameter_overrides=graph.overrides(params[name]))
            for name, cls in node_classes().items()
        }
        self.monitor = Monitor(context, DT, estimates=True)
        for n in [*self.nodes.values(), self.monitor.node]:
            executor.add_node(n)

    def spin_until(self, predicate: Callable[[], bool], timeout_s: float = 60.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.02)
            self.monitor.poll()
        return True

    def run_to(self, step: int, stall_s: float = 60.0) -> None:
        """Spin until the monitor has seen `step`. Fails when no new step came for
        stall_s (a stuck loop), not after a fixed total: under scripts/with-load this
        in-process loop ran ~57 steps/s, and 5000 steps missed the old 60 s total."""
        last, since = self.monitor.last_step, time.monotonic()
        while self.monitor.last_step < step:
            if self.monitor.last_step != last:
                last, since = self.monitor.last_step, time.monotonic()
            assert time.monotonic() - since < stall_s, (
                f"step {step} not reached: stuck at {last} for {stall_s:g} s"
            )
            self.executor.spin_once(timeout_sec=0.02)
            self.monitor.poll()

    def x(self) -> list[float]:
        return [self.monitor.x[k] for k in sorted(self.monitor.x)]

    def close(self) -> None:
        for n in self.nodes.values():
            self.executor.remove_node(n)
            n.destroy_node()
        self.executor.remove_node(self.monitor.node)
        self.monitor.close()


@pytest.fixture
def make_graph(ros_context: Any, executor: Any) -> Iterator[Callable[..., Graph]]:
    made: list[Graph] = []

    def factory(values: dict[str, object], **extra: object) -> Graph:
        g = Graph(ros_context, executor, values, extra)
        made.append(g)
        return g

    yield factory
    for g in made:
        g.close()


def swing(x: list[float]) -> float:
    t = [k * DT for k in range(len(x))]
    return float(metrics.compute(t, x, 0.12, [0.0] * len(x), None)["swing_mm"])


def test_lockstep_square_dfcf_equals_the_simulator(make_graph: Callable[..., Graph]) -> None:
    values = settings("paper-sim", "square", "dfcf")
    duration = 2.5
    n = round(duration / DT)
    # A loaded machine can stall a step past the default 0.5 s lockstep timeout; the
    # plant then resends it (a documented duplicate, test_lockstep.py), and this test
    # wants exact counts and no timeout.
    g = make_graph(values, lockstep=True, duration=duration, lockstep_timeout=60.0)
    t0 = time.monotonic()
    g.run_to(n - 1)
    wall = time.monotonic() - t0
    diag = g.monitor.diagnostics
    assert g.spin_until(
        lambda: (
            diag.get("controller", {}).get("cycles") == str(n)
            and diag.get("plant", {}).get("sent:/msbs/plant/state") == str(n)
        ),
        60.0,
    )
    sim = simulate(values, duration)
    x = g.x()
    print(f"lockstep in-process: {n} steps in {wall:.2f} s = {n / wall:.0f} steps/s")
    assert len(x) == n
    assert swing(x) == pytest.approx(sim.metrics()["swing_mm"], rel=0.01)
    assert x == sim.x  # same timing and seeds: the very same numbers
    fhat = [g.monitor.f_hat[k] for k in range(n)]
    assert fhat == sim.f_hat
    plant = g.nodes["plant"]
    assert plant.watch.timeouts == 0 and plant.complete
    # Every publisher counted what it sent (the diagnostics report it, above).
    assert g.nodes["ccd_sensor"].out.sent == n
    assert g.nodes["controller"].out.sent == n


def test_k_m_change_mid_run_changes_the_behaviour(make_graph: Callable[..., Graph]) -> None:
    values = settings("paper-sim", "square", "dfcf")
    g = make_graph(values, lockstep=True, duration=2.0)
    g.run_to(2400)  # square on since 1.0 s
    ctl = g.nodes["controller"]
    result = ctl.set_parameters([Parameter("k_m", value=0.0)])[0]
    assert result.successful, result.reason
    changed_at = g.monitor.last_step
    g.run_to(3999)
    assert ctl.ctl.k_m == 0.0 and ctl.get_parameter("k_m").value == 0.0
    assert ctl.mode == CoilCommand.MODE_VOLTAGE and ctl.target == 0.12
    x = g.x()
    same = simulate(values, 2.0).x
    assert x[:changed_at] == same[:changed_at]  # before the change: the k_m = 90 run
    after = slice(changed_at + 1, 4000)

    def worst(xs: list[float]) -> float:
        return max(abs(v - 0.12) for v in xs[after])

    # Without the compensation the load pushes the rod much further off the target.
    print(
        f"k_m 90 -> 0 at step {changed_at}: max deviation after {worst(x) * 1e3:.2f} mm, "
        f"unchanged {worst(same) * 1e3:.2f} mm"
    )
    assert worst(x) > 2 * worst(same)


def _param_client(ctl: Any) -> Any:
    from rclpy.parameter_client import AsyncParameterClient

    return AsyncParameterClient(ctl, "controller")


def _set_remote(g: Graph, name: str, value: object) -> Any:
    """Set a controller parameter through its parameter service (what ros2 param set does)."""
    client = _param_client(g.nodes["controller"])
    assert g.spin_until(lambda: client.services_are_ready(), 10.0)
    future = client.set_parameters([Parameter(name, value=value)])
    assert g.spin_until(future.done, 10.0)
    return future.result().results[0]


def test_out_of_range_and_bad_values_are_refused_with_a_reason(
    make_graph: Callable[..., Graph],
) -> None:
    g = make_graph(settings("paper-sim", "none", "pid"))
    ctl = g.nodes["controller"]
    result = _set_remote(g, "k_p", -5.0)
    assert not result.successful
    assert "k_p" in result.reason and "range" in result.reason
    assert ctl.get_parameter("k_p").value == 500.0 and ctl.ctl.loop.k_p == 500.0
    result = _set_remote(g, "compensation", "sideways")
    assert not result.successful and "compensation" in result.reason
    assert "none, voltage, current" in result.reason
    assert ctl.values["compensation"] == "none"
    result = _set_remote(g, "mass", 0.08)  # the controller's model is fixed at start-up
    assert not result.successful and "read-only" in result.reason
    result = _set_remote(g, "k_p", 600.0)
    assert result.successful
    assert ctl.get_parameter("k_p").value == 600.0 and ctl.ctl.loop.k_p == 600.0


def test_a_k_m_above_the_stability_threshold_is_refused(make_graph: Callable[..., Graph]) -> None:
    g = make_graph(settings("paper-sim", "square", "dfcf"))
    ctl = g.nodes["controller"]
    # The check uses the estimator's own values, once it has reported them.
    assert g.spin_until(lambda: ctl.guard.state == "ok", 20.0), ctl.guard.state
    result = _set_remote(g, "k_m", 105.0)  # paper Fig. 8: diverges above ~101 V/N
    assert not result.successful
    assert "unstable" in result.reason and "spectral radius" in result.reason
    assert ctl.ctl.k_m == 90.0 and ctl.get_parameter("k_m").value == 90.0
    result = _set_remote(g, "k_m", 98.0)
    assert result.successful, result.reason
    assert ctl.ctl.k_m == 98.0


def test_plant_and_estimator_parameters_apply_at_run_time(make_graph: Callable[..., Graph]) -> None:
    g = make_graph(settings("paper-sim", "none", "dfcf"), lockstep=True, duration=1.0)
    g.run_to(200)
    plant, est = g.nodes["plant"], g.nodes["disturbance_estimator"]
    assert plant.set_parameters([Parameter("disturbance", value="step")])[0].successful
    assert plant.profile(5.0) == pytest.approx(0.3)
    r = est.set_parameters([Parameter("r0", value=5000.0)])[0]
    assert r.successful and est.est.td.r0 == 5000.0
    bad = plant.set_parameters([Parameter("control_period", value=0.001)])[0]
    assert not bad.successful  # the period is fixed at start-up
    g.run_to(1999)
    assert plant.plant.in_gap


# ---------------------------------------------------------------------------- safety


class Harness:
    """The controller alone (real time), fed by the test through its topics."""

    def __init__(self, context: Any, executor: Any, **params: object) -> None:
        # The test feeds a sample every few ms, far slower than 2 kHz: the watchdog must
        # not take that for a stale stream (except where a test sets stale_timeout), so
        # the harness runs at 100 Hz with the longest stale timeout (10 periods = 0.1 s).
        if "stale_timeout" not in params:
            params.setdefault("control_period", 0.01)
            params["stale_timeout"] = 10.0
        from rclpy.node import Node

        from msbs_controller.controller_node import ControllerNode
        from msbs_interfaces.msg import CoilCommand, CoilCurrent, PositionMeasurement

        self.executor = executor
        self.ctl = ControllerNode(
            context=context, parameter_overrides=graph.overrides({"preset": "paper-sim", **params})
        )
        self.node = Node("safety_harness", context=context)
        qos = graph.publisher_qos()
        self.pos_pub = self.node.create_publisher(PositionMeasurement, topics.POSITION, qos)
        self.cur_pub = self.node.create_publisher(CoilCurrent, topics.CURRENT, qos)
        self.commands: list[Any] = []
        self.node.create_subscription(
            CoilCommand, topics.COMMAND, self.commands.append, graph.input_qos(lockstep=True)
        )
        self.pos = PositionMeasurement()
        self.cur = CoilCurrent()
        executor.add_node(self.ctl)
        executor.add_node(self.node)
        assert self.spin_until(
            lambda: (
                self.pos_pub.get_subscription_count() >= 1
                and self.ctl.out.pub.get_subscription_count() >= 1
            )
        )
        self.k = 0

    def spin_until(self, predicate: Callable[[], bool], timeout_s: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.01)
        return True

    def current_after(self, steps: int) -> None:
        """Publish the current of a step `steps` past the last sample (the plant stepping
        on while no position reaches the controller)."""
        self.cur.sample_index, self.cur.current, self.cur.valid = self.k - 1 + steps, 0.0, True
        self.cur_pub.publish(self.cur)

    def sample(
        self, y: float = 0.12, valid: bool = True, current: float = 0.0, current_valid: bool = True
    ) -> Any:
        """Publish step k's current and position; return the command answering it."""
        k = self.k
        self.k += 1
        self.cur.sample_index = self.pos.sample_index = k
        self.cur.current, self.cur.valid = current, current_valid
        self.pos.position, self.pos.valid = y, valid
        self.cur_pub.publish(self.cur)
        self.spin_until(lambda: False, 0.002)  # the current is taken with the position
        n = len(self.commands)
        self.pos_pub.publish(self.pos)
        assert self.spin_until(lambda: any(c.sample_index == k for c in self.commands[n:])), (
            f"no command for sample {k}"
        )
        return next(c for c in self.commands[n:] if c.sample_index == k)

    def position(self, k: int, y: float = 0.12) -> list[Any]:
        """Publish position k alone; the commands that came within 0.3 s."""
        n = len(self.commands)
        self.pos.sample_index, self.pos.position, self.pos.valid = k, y, True
        self.pos_pub.publish(self.pos)
        self.spin_until(lambda: False, 0.3)
        return self.commands[n:]

    def close(self) -> None:
        for n in (self.ctl, self.node):
            self.executor.remove_node(n)
            n.destroy_node()


@pytest.fixture
def harness(ros_context: Any, executor: Any) -> Iterator[Callable[..., Harness]]:
    made: list[Harness] = []

    def factory(**params: object) -> Harness:
        h = Harness(ros_context, executor, **params)
        made.append(h)
        return h

    yield factory
    for h in made:
        h.close()


def _ok(c: Any) -> bool:
    return not c.safe_output and c.status == STATUS_OK


def _safe(c: Any, status: int) -> bool:
    return c.safe_output and c.status == status and c.voltage == 0.0


BAD_SAMPLES = (
    {"y": math.nan},
    {"y": math.inf},
    {"y": -0.01},
    {"y": 0.5},
    {"valid": False},
    {"current": math.nan},
    {"current_valid": False},
)


def test_non_finite_out_of_gap_and_invalid_inputs_are_answered_with_the_held_command(
    harness: Callable[..., Harness],
) -> None:
    # Degrade, do not chop (issue 22): the last command, flagged invalid input, for at
    # most input_hold (20 ms); before, the safe output (0 V) on that very sample.
    h = harness()
    for _ in range(5):
        assert _ok(h.sample(y=0.119))  # 1 mm off the target: a voltage to hold
    for bad in BAD_SAMPLES:
        before = h.commands[-1].voltage
        c = h.sample(**bad)
        assert c.status == STATUS_INVALID_INPUT and not c.safe_output, bad
        assert c.voltage == before != 0.0, bad
        assert _ok(h.sample(y=0.119)), f"no recovery after {bad}"
    assert h.ctl.counts["held_samples"] == 7 and h.ctl.counts["invalid_samples"] == 0
    # Bad samples never reach the integrator: it holds what the good ones gave.
    integral = h.ctl.ctl.loop.integral
    h.sample(y=math.nan)
    assert h.ctl.ctl.loop.integral == integral


def test_with_no_hold_invalid_inputs_give_the_safe_output_at_once(
    harness: Callable[..., Harness],
) -> None:
    h = harness(input_hold=0.0)
    for _ in range(5):
        assert _ok(h.sample())
    for bad in BAD_SAMPLES:
        assert _safe(h.sample(**bad), STATUS_INVALID_INPUT), bad  # on that very sample
        assert _ok(h.sample()), f"no recovery after {bad}"
    assert h.ctl.counts["invalid_samples"] == 7 and h.ctl.counts["held_samples"] == 0


def test_a_stale_position_gives_the_safe_output_and_recovers(
    harness: Callable[..., Harness],
) -> None:
    h = harness()  # 10 periods of 10 ms: longer than the test takes per sample
    for _ in range(5):
        assert _ok(h.sample())
    n = len(h.commands)
    # Positions stop while the plant steps on (its currents keep coming): the watchdog
    # (stale_timeout periods, re-armed by each sample) commands 0 V; nothing else is sent
    # in between.
    h.current_after(10)
    assert h.spin_until(lambda: len(h.commands) > n)
    assert _safe(h.commands[n], STATUS_STALE_INPUT)
    assert h.ctl.counts["stale_events"] == 1
    assert h.spin_until(lambda: len(h.commands) > n + 3)  # and holds it while stale
    assert all(_safe(c, STATUS_STALE_INPUT) for c in h.commands[n:])
    h.k += 10
    assert _ok(h.sample())  # good data again: control resumes on that sample


def test_a_stall_of_the_whole_plant_side_is_no_stale_position(
    harness: Callable[..., Harness],
) -> None:
    """Positions and currents both stop (the plant's process stalled with the controller's,
    or the run ended): no step went unanswered, so the watchdog sends nothing."""
    h = harness()
    for _ in range(3):
        assert _ok(h.sample())
    n = len(h.commands)
    h.spin_until(lambda: False, 0.5)  # 5 stale timeouts of 0.1 s
    assert h.commands[n:] == [] and h.ctl.counts["stale_events"] == 0
    h.current_after(10)  # now the plant has moved on without a position reaching us
    assert h.spin_until(lambda: len(h.commands) > n)
    assert _safe(h.commands[n], STATUS_STALE_INPUT)


def test_a_stale_current_gives_the_safe_output(harness: Callable[..., Harness]) -> None:
    h = harness(stale_timeout=2.0)
    assert h.sample().sample_index == 0
    # Positions keep coming but the current stream stops at step 0: from position 2 on
    # the current is two periods old, and each answer is the safe output.
    pos = h.pos
    for k in range(1, 6):
        n = len(h.commands)
        pos.sample_index, pos.position, pos.valid = k, 0.12, True
        h.pos_pub.publish(pos)
        assert h.spin_until(lambda kk=k, nn=n: any(c.sample_index == kk for c in h.commands[nn:]))
        c = next(c for c in h.commands[n:] if c.sample_index == k)
        assert _safe(c, STATUS_STALE_INPUT) if k >= 2 else _ok(c), (k, c)


def test_estop_holds_zero_volts_until_rearmed(harness: Callable[..., Harness]) -> None:
    from std_srvs.srv import Trigger

    h = harness()
    assert _ok(h.sample(y=0.115))
    estop = h.node.create_client(Trigger, "/controller/estop")
    rearm = h.node.create_client(Trigger, "/controller/rearm")
    assert h.spin_until(lambda: estop.service_is_ready() and rearm.service_is_ready())

    def call(client: Any) -> Any:
        f = client.call_async(Trigger.Request())
        assert h.spin_until(f.done)
        return f.result()

    r = call(estop)
    assert r.success and "e-stop" in r.message
    assert _safe(h.commands[-1], STATUS_ESTOP)  # sent at once, not at the next sample
    for _ in range(3):
        assert _safe(h.sample(y=0.115), STATUS_ESTOP)  # good data: still 0 V
    r = call(rearm)
    assert r.success and "re-armed" in r.message
    assert _ok(h.sample(y=0.115))


def test_the_voltage_never_exceeds_u_max(harness: Callable[..., Harness]) -> None:
    h = harness(u_max=20.0)
    for y in (0.01, 0.2, 0.01):  # far off the target: i_ref at its limit, u beyond 20 V
        c = h.sample(y=y)
        assert c.saturated and abs(c.voltage) == 20.0


def test_unstable_start_up_parameters_are_refused(ros_context: Any) -> None:
    from msbs.params import ParamError
    from msbs_controller.controller_node import ControllerNode

    # The PID alone is unstable without k_d: refused in the constructor (exit 2 in a
    # process, see test_a_node_with_unstable_start_up_values_exits_2).
    with pytest.raises(ParamError, match="unstable"):
        ControllerNode(
            context=ros_context,
            parameter_overrides=graph.overrides({"preset": "paper-sim", "k_d": 0.0}),
        )
    with pytest.raises(ParamError, match="target=0.2399"):
        ControllerNode(
            context=ros_context,
            parameter_overrides=graph.overrides({"preset": "paper-sim", "target": 0.2399}),
        )


def test_a_refused_plant_or_controller_leaves_nothing_in_the_graph(ros_context: Any) -> None:
    """A node whose constructor refuses its parameters is destroyed before the error goes
    on (msbs_graph.shutdown). Before, it stayed in the graph, its services listed, until
    the garbage collector found the object, beside the next plant or controller of the
    process. The collector is held off here, so only the node's own destruction clears it.
    (A refused hardware bridge: tests/msbs_rig/test_bridge.py.)"""
    import gc

    from rclpy.node import Node
    from trigger_call import polled

    from msbs.params import ParamError
    from msbs_controller.controller_node import ControllerNode
    from msbs_plant.plant_node import PlantNode

    look = Node("look", context=ros_context)

    def listed() -> list[str]:
        """The nodes plant and controller and their services; not ~/get_type_description,
        which rclpy (Jazzy) keeps listed while a destroyed node's object lives."""
        names = ("plant", "controller")
        nodes = [n for n, _ in look.get_node_names_and_namespaces() if n in names]
        services = [
            s
            for s, _ in look.get_service_names_and_types()
            if s.split("/")[1] in names and not s.endswith("/get_type_description")
        ]
        return nodes + services

    gc.disable()
    try:
        with pytest.raises(ParamError, match="u_max: value is out of range"):
            PlantNode(context=ros_context, parameter_overrides=graph.overrides({"u_max": -1.0}))
        with pytest.raises(ParamError, match="unstable"):
            ControllerNode(
                context=ros_context,
                parameter_overrides=graph.overrides({"preset": "paper-sim", "k_d": 0.0}),
            )
        assert polled(lambda: "look" in look.get_node_names(), 10.0)
        assert listed() == [], listed()
        # The check can fail: a plant that was built is listed, with its services.
        kept = PlantNode(context=ros_context)
        assert polled(lambda: "plant" in listed() and "/plant/estop" in listed(), 10.0)
        kept.destroy_node()
        assert listed() == [], listed()
    finally:
        gc.enable()
        look.destroy_node()


# ------------------------------------------------------------- sample index (real time)


def test_a_restart_of_the_sample_index_is_a_resync_that_is_answered(
    harness: Callable[..., Harness],
) -> None:
    h = harness()
    for _ in range(10):
        assert _ok(h.sample())
    h.k = 0  # the plant or rig restarts: indices from 0 again
    for k in range(5):
        c = h.sample()
        assert c.sample_index == k and _ok(c), (k, c)
    assert h.ctl.counts["index_resyncs"] == 1
    assert h.ctl.report()[2]["index_resyncs"] == 1  # in the diagnostics


def test_a_sample_ahead_of_the_ccds_next_leaves_that_one_late_not_a_restart(
    harness: Callable[..., Harness],
) -> None:
    """A second writer's sample two ahead (a forgery, another run's), then the CCD's own
    next one: that one came after a newer sample, so it is late, dropped and counted, and
    the loop goes on; before, it was a backward jump, a resync, and the loop started
    afresh (the harness runs at 100 Hz: the late window is one sample)."""
    h = harness()
    for _ in range(10):
        assert _ok(h.sample())
    ahead = h.position(h.k + 1)  # sample 11 while the CCD's next is 10
    assert [c.sample_index for c in ahead] == [11] and _ok(ahead[0]), ahead
    assert h.position(10) == []  # the CCD's own 10, late: no answer
    h.k = 12
    for _ in range(3):
        assert _ok(h.sample())
    assert h.ctl.counts["late_samples"] == 1 and h.ctl.counts["index_resyncs"] == 0
    assert h.ctl.report()[2]["late_samples"] == 1  # in the diagnostics


def test_a_far_future_index_is_rejected_and_does_not_mute_the_controller(
    harness: Callable[..., Harness],
) -> None:
    h = harness()
    for _ in range(3):
        assert _ok(h.sample())
    got = h.position(2**64 - 1)
    # At once the safe output; then (no accepted sample re-arms it) the watchdog's.
    assert got and _safe(got[0], STATUS_INVALID_INPUT), got
    assert all(c.safe_output and c.sample_index == 2 for c in got)  # the last trusted index
    assert h.ctl.counts["invalid_indices"] == 1
    for _ in range(3):  # later samples are answered as before
        assert _ok(h.sample())


@pytest.mark.parametrize(
    ("index", "counter"), [(2, "duplicate_samples"), (1, "late_samples")], ids=["duplicate", "late"]
)
def test_only_accepted_samples_re_arm_the_watchdog(
    harness: Callable[..., Harness], index: int, counter: str
) -> None:
    h = harness()
    for _ in range(3):
        assert _ok(h.sample())
    # The same sample again and again (answered already), or the one before it (late: the
    # window is one sample at the harness's 100 Hz): dropped, and no re-arm, so the
    # watchdog gives the safe output after 10 periods (0.1 s) all the same.
    n = len(h.commands)
    h.current_after(10)  # the plant has moved on
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline and not any(
        _safe(c, STATUS_STALE_INPUT) for c in h.commands[n:]
    ):
        h.pos.sample_index = index
        h.pos_pub.publish(h.pos)
        h.spin_until(lambda: False, 0.01)
    assert any(_safe(c, STATUS_STALE_INPUT) for c in h.commands[n:]), h.commands[n:]
    assert h.ctl.counts[counter] > 0 and h.ctl.counts["index_resyncs"] == 0


# ------------------------------------------------------------- estimate freshness


def _estimate(h: Harness, k: int, f: float, valid: bool = True) -> None:
    from msbs_interfaces.msg import DisturbanceEstimate

    if not hasattr(h, "est_pub"):
        h.est_pub = h.node.create_publisher(
            DisturbanceEstimate, topics.ESTIMATE, graph.publisher_qos()
        )
        assert h.spin_until(lambda: h.est_pub.get_subscription_count() >= 1)
    h.est_pub.publish(
        DisturbanceEstimate(sample_index=k, estimator="td", disturbance_estimate=f, valid=valid)
    )
    h.spin_until(lambda: False, 0.002)


def _report_estimator(h: Harness) -> None:
    """What a disturbance_estimator at the preset's values reports (loop_values)."""
    from msbs.estimation.params import ESTIMATOR_PARAMS
    from msbs_graph.loop_values import LoopValues

    lv = LoopValues(h.node, "disturbance_estimator", None)
    lv.publish({**ESTIMATOR_PARAMS.defaults("paper-sim"), "control_period": 0.01, "h": 0.01})
    assert h.spin_until(lambda: h.ctl.guard.state == "ok"), h.ctl.guard.state


def test_stale_or_invalid_estimates_give_no_compensation(harness: Callable[..., Harness]) -> None:
    h = harness(compensation="voltage", k_m=30.0)  # stable at the harness's 100 Hz
    _report_estimator(h)
    for _ in range(3):
        assert _ok(h.sample())
    k = h.k
    _estimate(h, k - 1, 0.3)  # fresh: the estimate of the previous sample
    c = h.sample()
    assert c.compensation != 0.0 and h.ctl.estimate_use == "fresh"
    _estimate(h, h.k - 1, 0.3, valid=False)  # marked invalid
    c = h.sample()
    assert c.compensation == 0.0 and _ok(c) and "invalid" in h.ctl.estimate_use
    h.k += 90  # a gap in the samples (accepted: under one second of them)
    h.sample()
    _estimate(h, h.k - 1 - 50, -0.3)  # valid but 50 samples old (issue 12: 1999 gave -27 V)
    c = h.sample()
    assert c.compensation == 0.0 and "stale" in h.ctl.estimate_use
    for _ in range(12):  # no newer estimate: the last good one ages out
        c = h.sample()
    assert c.compensation == 0.0
    assert h.ctl.counts["estimate_unused_cycles"] >= 14
    fields = h.ctl.report()[2]
    assert "stale" in fields["estimate_use"] and fields["estimate_unused_cycles"] >= 14


def test_no_compensation_before_the_estimators_values_are_checked(
    harness: Callable[..., Harness],
) -> None:
    h = harness(compensation="voltage", k_m=30.0)
    assert h.ctl.guard.state == "pending"
    h.sample()
    _estimate(h, h.k - 1, 0.3)
    c = h.sample()
    assert c.compensation == 0.0 and "whole-loop check" in h.ctl.estimate_use


# ------------------------------------------------------------------------ params files

CONFIG = Path(__file__).resolve().parents[2] / "src" / "msbs_bringup" / "config"


@pytest.mark.parametrize("preset", PRESETS)
def test_params_files_hold_every_parameter_at_the_preset_defaults(preset: str) -> None:
    doc = yaml.safe_load((CONFIG / f"{preset}.yaml").read_text())
    for name, cls in node_classes().items():
        params = doc[name]["ros__parameters"]
        expected = {"preset": preset, **cls.TABLE.defaults(preset)}
        assert params == expected, name
        for k, v in params.items():  # floats stay floats, so rcl parses them as doubles
            assert type(v) is type(expected[k]), (name, k)


def test_a_node_reads_its_params_file(ros_context: Any) -> None:
    from msbs_plant.plant_node import PlantNode

    node = PlantNode(
        context=ros_context, cli_args=["--ros-args", "--params-file", str(CONFIG / "rig.yaml")]
    )
    try:
        assert node.params.preset == "rig"
        assert node.plant.L == 0.010 and node.values["coil_distance"] == 0.312
    finally:
        node.destroy_node()


def test_docs_list_every_node_parameter() -> None:
    text = (CONFIG.parent.parent.parent / "docs" / "graph.md").read_text()
    for name, cls in node_classes().items():
        missing = [s.name for s in cls.TABLE if f"`{s.name}`" not in text]
        assert not missing, f"docs/graph.md lacks {name}'s {missing}"
