"""The 6-DOF graph in one process (launch-free): its four nodes in lockstep equal the
offline 6-DOF simulator (msbs.sixdof.simulator.simulate_6dof) sample for sample, a bad
parameter is refused by name (issue 24 stage 3b; docs/model-6dof.md, Section 15), and the
controller follows the plant's e-stop latch (/msbs/sixdof/safety).

The nodes are built in the test's own Context (tests/conftest.py: isolated domain) from
the same values as `msbs sim --dof 6` (settings_6dof), each given the values its table
declares; a recorder node here reads the loop's five topics and is named in the plant's
`wait_for`, so step 0 waits until it has matched them.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
import rclpy  # noqa: F401 - the node graph needs it; a missing rclpy fails, never skips
from rclpy.node import Node
from rclpy.parameter import Parameter
from trigger_call import call_trigger, spun

import msbs_graph as graph
from msbs.control.dfcf import STATUS_ESTOP, STATUS_OK
from msbs.params import ParamError
from msbs.sixdof.simulator import settings_6dof, simulate_6dof
from msbs.topics import SIXDOF_LOOP_TOPICS
from msbs_controller.sixdof_controller_node import SixDofControllerNode
from msbs_estimator.sixdof_estimator_node import SixDofEstimatorNode
from msbs_graph import wire
from msbs_graph.qos import input_qos
from msbs_graph.readiness import Readiness
from msbs_graph.safety import REARM_REFUSED
from msbs_interfaces.msg import (
    CoilCommands,
    CoilCurrents,
    PoseMeasurement,
    SixDofPlantState,
    WrenchEstimate,
)
from msbs_plant.sixdof_plant_node import SixDofPlantNode
from msbs_plant.sixdof_pose_node import SixDofPoseNode

RECORDER = "sixdof_test_recorder"
NODES = (SixDofPlantNode, SixDofPoseNode, SixDofEstimatorNode, SixDofControllerNode)
TYPES = (SixDofPlantState, CoilCurrents, PoseMeasurement, WrenchEstimate, CoilCommands)
# The square x-load and the 0.05 N y-step, both from 0.1 s (they share the start), the
# square on and off every 0.2 s: 0.6 s hold two square edges up and one down.
OVERRIDES = {
    "disturbance_start": 0.1,
    "disturbance_period": 0.4,
    "load_y": "step",
    "load_y_amplitude": 0.05,
}


def node_values(cls: type, values: dict[str, object], **extra: object) -> dict[str, Any]:
    """The values of a run that node class `cls` declares, plus `extra` it declares."""
    names = set(cls.TABLE.names())  # type: ignore[attr-defined]
    out = {"preset": values["preset"]}
    out.update({n: v for n, v in values.items() if n in names})
    out.update({n: v for n, v in extra.items() if n in names})
    return out


class Recorder:
    """Every message of the 6-DOF loop topics, unpacked, by step; reports its readiness
    (in:<topic>) so the plant's start gate waits for it."""

    def __init__(self, context: Any) -> None:
        self.node = Node(RECORDER, context=context)
        self.got: dict[str, dict[int, Any]] = {t: {} for t in SIXDOF_LOOP_TOPICS}
        self.subs = []
        for topic, msg_type in zip(SIXDOF_LOOP_TOPICS, TYPES, strict=True):
            unpack = wire.codec(msg_type).unpack

            def take(raw: bytes, topic: str = topic, unpack: Any = unpack) -> None:
                rec = unpack(raw)
                k = rec.step if topic == SIXDOF_LOOP_TOPICS[0] else rec.sample_index
                self.got[topic].setdefault(k, rec)

            self.subs.append(
                self.node.create_subscription(msg_type, topic, take, input_qos(True), raw=True)
            )
        self.readiness = Readiness(self.node, self.counts)

    def counts(self) -> dict[str, int]:
        return {
            "in:" + t: s.get_publisher_count()
            for t, s in zip(SIXDOF_LOOP_TOPICS, self.subs, strict=True)
        }

    def series(self, topic: str, first: str, width: int, n: int) -> np.ndarray:
        """Fields `first` ... (`width` of them) of steps 0..n-1 of `topic`, as rows."""
        j = wire.codec(TYPES[SIXDOF_LOOP_TOPICS.index(topic)]).fields.index(first)
        return np.array([self.got[topic][k][j : j + width] for k in range(n)], dtype=float)


@pytest.fixture
def executor(ros_context: Any) -> Iterator[Any]:
    ex: Any = graph.make_executor("events", ros_context)
    yield ex
    ex.shutdown()


@pytest.fixture
def build(ros_context: Any, executor: Any) -> Iterator[Callable[..., dict[str, Any]]]:
    made: list[Any] = []

    def factory(values: dict[str, object], **extra: object) -> dict[str, Any]:
        nodes = {}
        for cls in NODES:
            params = node_values(cls, values, lockstep=True, **extra)
            node = cls(context=ros_context, parameter_overrides=graph.overrides(params))
            made.append(node)
            executor.add_node(node)
            nodes[node.get_name()] = node
        return nodes

    yield factory
    for n in made:
        executor.remove_node(n)
        n.destroy_node()


def spin_until(executor: Any, done: Callable[[], int], target: int, stall_s: float = 60.0) -> None:
    """Spin until done() reaches `target`; fails when it made no progress for stall_s."""
    last, since = done(), time.monotonic()
    while done() < target:
        if done() != last:
            last, since = done(), time.monotonic()
        assert time.monotonic() - since < stall_s, f"stuck at {last} of {target}"
        executor.spin_once(timeout_sec=0.02)


def _same(name: str, graph_rows: np.ndarray, sim_rows: np.ndarray) -> None:
    """Bit for bit (NaN where NaN); names the first step and column that differ."""
    assert graph_rows.shape == sim_rows.shape, (name, graph_rows.shape, sim_rows.shape)
    same = (graph_rows == sim_rows) | (np.isnan(graph_rows) & np.isnan(sim_rows))
    if not same.all():
        k, j = np.argwhere(~same)[0]
        pytest.fail(
            f"{name}: step {k} column {j}: graph {graph_rows[k, j]!r} sim {sim_rows[k, j]!r}"
        )


def _lockstep_equals_sim(
    ros_context: Any,
    executor: Any,
    build: Callable[..., dict[str, Any]],
    values: dict[str, object],
    duration: float,
) -> tuple[Any, dict[str, Any]]:
    """Run the four nodes in lockstep for `duration` and check every sample of the loop's
    series bit for bit against `simulate_6dof` of the same values; (the offline result,
    the nodes)."""
    n = round(duration / 0.0005)
    rec = Recorder(ros_context)
    executor.add_node(rec.node)
    try:
        # A loaded machine can stall a step past the default 0.5 s timeout; a resend is
        # a documented duplicate, and this test wants no timeout.
        nodes = build(values, duration=duration, wait_for=RECORDER, lockstep_timeout=60.0)
        t0 = time.monotonic()
        commands = rec.got[SIXDOF_LOOP_TOPICS[4]]
        spin_until(executor, lambda: len(commands), n)
        wall = time.monotonic() - t0
        sim = simulate_6dof(values, duration, check=False)
        state, current, pose, estimate, command = SIXDOF_LOOP_TOPICS
        print(f"6-DOF lockstep in-process: {n} steps in {wall:.2f} s = {n / wall:.0f} steps/s")
        assert len(sim.t) == n and sim.held_in_gap
        true_pose = np.hstack(
            [rec.series(state, "pose_position_x", 3, n), rec.series(state, "pitch", 2, n)]
        )
        _same("true pose", true_pose, sim.pose)
        _same("true currents", rec.series(state, "current_0", 10, n), sim.currents)
        _same("loads", rec.series(state, "load_axes_0", 5, n), sim.loads)
        _same("measured pose", rec.series(pose, "position_x", 5, n), sim.measured)
        _same("coil voltages", rec.series(command, "voltage_0", 10, n), sim.voltages)
        _same("demand", rec.series(command, "demand_0", 5, n), sim.demand)
        _same("achieved", rec.series(command, "achieved_0", 5, n), sim.achieved)
        _same("estimates", rec.series(estimate, "estimate_0", 5, n), sim.estimates)
        plant = nodes["plant"]
        assert plant.complete and plant.watch.timeouts == 0 and plant.stepper.resends == 0
        assert nodes["controller"].out.sent == n and nodes["pose_sensor"].out.sent == n
        assert len(rec.got[state]) == n and len(rec.got[current]) == n
        return sim, nodes
    finally:
        executor.remove_node(rec.node)
        rec.node.destroy_node()


def test_sixdof_lockstep_equals_the_offline_simulator(
    ros_context: Any, executor: Any, build: Callable[..., dict[str, Any]]
) -> None:
    values = settings_6dof("paper-sim", "square", "dfcf", OVERRIDES)
    sim, nodes = _lockstep_equals_sim(ros_context, executor, build, values, 0.6)
    # The run did something: the x load moved the rod and the y step pushed it.
    assert np.ptp(sim.pose[200:, 0]) > 1e-4 and np.ptp(sim.pose[200:, 1]) > 1e-5
    # The whole-loop check ran with each peer's reported values, and passed.
    for name in ("controller", "disturbance_estimator"):
        guard = nodes[name].loop_guard
        assert guard.passed and guard.guard.peers(), (name, guard.guard.reason)


def test_sixdof_lockstep_lift_off_equals_the_offline_simulator(
    ros_context: Any, executor: Any, build: Callable[..., dict[str, Any]]
) -> None:
    # The rod rests on the support 5 mm below hover and is lifted along the 1 s ramp;
    # 0.55 s holds the rest on the support, the lift-off (0.358 s at paper-sim) and the
    # ramp's start from 0.5 s.
    values = settings_6dof("paper-sim", "liftoff", "dfcf")
    assert values["support"] == "edges" and values["lift_time"] == 1.0
    sim, nodes = _lockstep_equals_sim(ros_context, executor, build, values, 0.55)
    assert nodes["plant"].plant.support is not None
    assert nodes["controller"].ctl.reference is not None
    # The run did something: the support held the rod 5 mm down at first (its centre at
    # support_z), then the ramp moved z up.
    z = sim.pose[:, 2]
    assert abs(z[0] - values["z0"]) < 1e-4 and z[-1] > z[900] + 1e-6


def test_bad_parameters_are_refused_by_name(
    ros_context: Any, build: Callable[..., dict[str, Any]]
) -> None:
    values = settings_6dof("paper-sim", "hover", "dfcf")
    nodes = build(values)
    ctl, est = nodes["controller"], nodes["disturbance_estimator"]
    result = ctl.set_parameters([Parameter("lateral_k_p", value=-1.0)])[0]
    assert not result.successful and "lateral_k_p" in result.reason, result.reason
    # In range, but the linearised 6-DOF loop loses y and z without their damping.
    result = ctl.set_parameters([Parameter("lateral_k_d", value=0.0)])[0]
    assert not result.successful, result.reason
    assert "unstable" in result.reason and "z axis" in result.reason, result.reason
    assert ctl.get_parameter("lateral_k_d").value == values["lateral_k_d"]
    assert ctl.ctl.settings.lateral_k_d == values["lateral_k_d"]
    result = ctl.set_parameters([Parameter("lateral_k_d", value=5.0)])[0]
    assert result.successful, result.reason
    assert ctl.ctl.settings.lateral_k_d == 5.0
    # The estimator's side of the same check: a slow acceleration filter loses x.
    result = est.set_parameters([Parameter("accel_cutoff", value=1.0)])[0]
    assert not result.successful and "x axis" in result.reason, result.reason
    result = est.set_parameters([Parameter("estimator", value="leso")])[0]
    assert not result.successful and "TD chain" in result.reason, result.reason
    assert est.get_parameter("estimator").value == "td"
    # At start-up: the same values end the node with the reason (exit 2 under main).
    bad = node_values(SixDofControllerNode, values, lockstep=True, angle_k_p=0.0)
    with pytest.raises(ParamError, match="pitch axis"):
        SixDofControllerNode(
            node_name="controller_bad",
            context=ros_context,
            parameter_overrides=graph.overrides(bad),
        )
    plain = node_values(SixDofPoseNode, values, lockstep=False)
    with pytest.raises(ParamError, match="lockstep"):
        SixDofPoseNode(
            node_name="pose_rt", context=ros_context, parameter_overrides=graph.overrides(plain)
        )


def _call(node: Node, executor: Any, service: str) -> Any:
    """Call std_srvs/Trigger `service` from `node`, spinning `executor` until it answers."""
    return call_trigger(node, spun(executor), service, answer=30.0)


def test_the_controller_follows_the_plants_latch(
    ros_context: Any, executor: Any, build: Callable[..., dict[str, Any]]
) -> None:
    values = settings_6dof("paper-sim", "hover", "dfcf")
    rec = Recorder(ros_context)
    executor.add_node(rec.node)
    commands = rec.got[SIXDOF_LOOP_TOPICS[4]]
    fields = wire.codec(CoilCommands).fields
    status, volts = fields.index("status"), fields.index("voltage_0")

    def command(k: int) -> tuple[int, list[float]]:
        spin_until(executor, lambda: len(commands), k + 1)
        c = commands[k]
        return c[status], list(c[volts : volts + 10])

    try:
        nodes = build(values, duration=60.0, wait_for=RECORDER, lockstep_timeout=60.0)
        plant, ctl = nodes["plant"], nodes["controller"]
        assert command(100)[0] == STATUS_OK
        assert _call(rec.node, executor, "/plant/estop").success
        spin_until(executor, lambda: int(ctl.plant_latch.estopped), 1)
        # The controller latched with the plant: its commands say e-stop, 0 V on each coil.
        k = ctl.answered_k + 1
        assert command(k) == (STATUS_ESTOP, [0.0] * 10)
        assert plant.guard.estopped and ctl.ctl.estopped
        r = _call(rec.node, executor, "/controller/rearm")
        assert not r.success and r.message == REARM_REFUSED
        assert ctl.ctl.estopped
        # The plant's re-arm clears both: control resumes with the next sample.
        r = _call(rec.node, executor, "/plant/rearm")
        assert r.success, r.message
        spin_until(executor, lambda: int(not ctl.plant_latch.estopped), 1)
        k = ctl.answered_k + 1
        s, u = command(k)
        assert s == STATUS_OK and any(v != 0.0 for v in u)
        assert not plant.guard.estopped and not ctl.ctl.estopped
        assert plant.guard.estop_reason == "" and plant.watch.timeouts == 0
    finally:
        executor.remove_node(rec.node)
        rec.node.destroy_node()


@pytest.mark.parametrize("msg_type", TYPES, ids=lambda t: t.__name__)
def test_the_wire_codec_carries_the_sixdof_messages(msg_type: type) -> None:
    # Fixed-size arrays are one flat field per element (msbs_graph.wire): what the codec
    # packs, rclpy reads as the message, and what rclpy writes, the codec reads back.
    from rclpy.serialization import deserialize_message, serialize_message

    codec = wire.codec(msg_type)
    kinds = {"d": 0.5, "?": True, "B": 3, "Q": 7, "I": 9, "i": -2}
    values = [
        "td" if code is None else kinds[code] * (1 + j % 3) if code != "?" else j % 2 == 0
        for j, code in enumerate(codec._codes)
    ]
    msg = deserialize_message(codec.pack(*values), msg_type)
    assert tuple(codec.unpack(serialize_message(msg))) == tuple(values)
    if msg_type is CoilCommands:
        assert list(msg.voltage) == values[4:14] and msg.status == values[42]
