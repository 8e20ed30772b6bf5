"""The ROS side of the hardware bridge's tests, shared by tests/msbs_rig/test_bridge.py (the
bridge alone, against the emulator or a fake rig) and tests/graph/test_bridge_loop.py (the
bridge with the estimator and controller): the emulator with its plant and CCD recorded,
the test's own executor (the graph's EventsExecutor, spun by the test), nodes in it, and a
listener on the loop's topics and /diagnostics.

A shared module at tests/ (on sys.path through tests/conftest.py), since a test module is
importable from another only when pytest collected its directory. It imports rclpy, ROS
messages, msbs_graph, msbs and msbs_rig's pure modules, never a node module: what it
builds is the node class a test hands it. The fixtures executor, add_node, spin_until
and listen are defined as `<name>_fixture` (so a test's argument of that name does not
shadow an import) and imported as such into the test modules that use them.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rig_doubles import KEY
from std_srvs.srv import Trigger
from trigger_call import call_trigger, spun

import msbs_rig
from msbs.plant.model import Plant, PlantSettings
from msbs.plant.sensors import CcdSensor, CcdSettings
from msbs.topics import COMMAND, CURRENT, DIAGNOSTICS, POSITION, STATE
from msbs_graph.parameters import overrides
from msbs_graph.process import make_executor
from msbs_interfaces.msg import CoilCommand, CoilCurrent, PlantState, PositionMeasurement
from msbs_rig.emulator import TABLE as RIG_TABLE
from msbs_rig.emulator import EmulatorConfig, RigEmulator

# The environment of a child process that must import msbs_rig from the source tree.
ENV = {
    **os.environ,
    "PYTHONPATH": os.pathsep.join(
        [str(Path(msbs_rig.__file__).resolve().parent.parent), os.environ.get("PYTHONPATH", "")]
    ),
}


def write_key(tmp_path_factory: pytest.TempPathFactory) -> str:
    """KEY in a key file as an operator keeps it (hex, mode 0600); its path."""
    path = tmp_path_factory.mktemp("key") / "rig.key"
    path.write_text(KEY.hex() + "\n")
    path.chmod(0o600)
    return str(path)


# -- the rig side, instrumented -------------------------------------------------------------
class RecordingPlant(Plant):
    """The emulator's plant, keeping the true x(k) of every step (as simulate() does)."""

    def __init__(self, p: dict) -> None:
        super().__init__(PlantSettings.from_values(p))
        self.xs: list[float] = []

    def step(self, u: float, f_d: float) -> None:
        self.xs.append(self.x)
        super().step(u, f_d)


class RecordingCcd(CcdSensor):
    """The emulator's CCD, keeping every measurement it sent (one per step)."""

    def __init__(self, p: dict) -> None:
        super().__init__(CcdSettings.from_values(p))
        self.ys: list[float] = []

    def sample(self, x: float) -> tuple[float, bool]:
        y, ok = super().sample(x)
        self.ys.append(y)
        return y, ok


class Applied6:
    """A 6-DOF emulator's plant side, recording the ten voltages its plant was held at each
    step (the coils' truth: what the bridge got through). SixDofPlantSide has slots, so it
    is wrapped: `Applied6(emu)` puts itself in `emu.side`."""

    def __init__(self, emu: Any) -> None:
        self.by_step: dict[int, tuple[float, ...]] = {}
        self.side = emu.side
        emu.side = self

    @property
    def plant(self) -> Any:
        return self.side.plant

    def sample(self) -> Any:
        return self.side.sample()

    def hold(self, u: list[float], load: Any) -> None:
        self.by_step[self.side.plant.k] = tuple(u)
        self.side.hold(u, load)


def rig(values: dict, **kw: Any) -> tuple[RigEmulator, list[str]]:
    """A rig emulator for `values` (settings as `msbs sim` makes them) with KEY, its plant
    and CCD recorded, not yet running; and the list its log lines go to."""
    lines: list[str] = []
    cfg = EmulatorConfig(
        preset=str(values["preset"]),
        port=0,
        host_port=9,
        key=KEY,
        overrides={k: v for k, v in values.items() if k in RIG_TABLE},
        **kw,
    )
    emu = RigEmulator(cfg, log=lines.append)
    emu.plant = RecordingPlant(emu.p)
    emu.ccd = RecordingCcd(emu.p)
    return emu, lines


# -- the ROS side ----------------------------------------------------------------------------
def params_for(cls: type, values: dict, **extra: object) -> dict:
    """The entries of `values` that node class `cls` declares (and the preset), `extra`
    on top: its parameter overrides."""
    names = set(cls.TABLE.names()) | {"preset"}
    return {**{k: v for k, v in values.items() if k in names}, **extra}


@pytest.fixture(name="executor")
def executor_fixture(ros_context: Any) -> Iterator[Any]:
    """The graph's own executor choice (EventsExecutor, served with spin_once)."""
    ex = make_executor("events", ros_context)
    yield ex
    ex.shutdown()


@pytest.fixture(name="add_node")
def add_node_fixture(ros_context: Any, executor: Any) -> Iterator[Callable[..., Any]]:
    """add_node(cls, **params): an msbs node (or, for a name, a plain Node) in the test's
    context and executor; destroyed after the test."""
    nodes: list[Any] = []

    def factory(cls: type | str, **params: object) -> Any:
        if isinstance(cls, str):
            node = Node(cls, context=ros_context)
        else:
            node = cls(context=ros_context, parameter_overrides=overrides(params))
        nodes.append(node)
        executor.add_node(node)
        return node

    def remove(node: Any) -> None:
        """Destroy one node now (a process that dies), not at the end of the test. The
        EventsExecutor may still hold events of a removed node: spin them off first."""
        nodes.remove(node)
        executor.remove_node(node)
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        node.destroy_node()

    factory.remove = remove  # type: ignore[attr-defined]
    yield factory
    for node in reversed(nodes):
        executor.remove_node(node)
        node.destroy_node()


@pytest.fixture(name="spin_until")
def spin_until_fixture(executor: Any) -> Callable[..., bool]:
    """spin_until(predicate, timeout_sec): spin the test's executor until it holds."""
    return spun(executor)


@dataclass
class Listener:
    """What reaches the topics: sample_index and payload of every message, diagnostics."""

    position: list[tuple[int, float, bool]] = field(default_factory=list)
    current: list[tuple[int, float, bool]] = field(default_factory=list)
    state: list[PlantState] = field(default_factory=list)
    command: list[CoilCommand] = field(default_factory=list)
    diagnostics: list[tuple[int, str, dict[str, str]]] = field(default_factory=list)
    node: Any = None

    def diag(self) -> dict[str, str]:
        return self.diagnostics[-1][2] if self.diagnostics else {}

    def call(self, spin_until: Callable[..., bool], service: str) -> Trigger.Response:
        return call_trigger(self.node, spin_until, service)


@pytest.fixture(name="listen")
def listen_fixture(add_node: Callable[..., Any]) -> Callable[..., Listener]:
    def factory(*topics: str) -> Listener:
        out = Listener()
        node = out.node = add_node("listener")
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=100000, reliability=ReliabilityPolicy.RELIABLE
        )
        if POSITION in topics:
            node.create_subscription(
                PositionMeasurement,
                POSITION,
                lambda m: out.position.append((m.sample_index, m.position, m.valid)),
                qos,
            )
        if CURRENT in topics:
            node.create_subscription(
                CoilCurrent,
                CURRENT,
                lambda m: out.current.append((m.sample_index, m.current, m.valid)),
                qos,
            )
        if STATE in topics:
            node.create_subscription(PlantState, STATE, out.state.append, qos)
        if COMMAND in topics:
            node.create_subscription(CoilCommand, COMMAND, out.command.append, qos)

        def on_diag(msg: DiagnosticArray) -> None:
            for st in msg.status:
                if st.name == "plant":
                    out.diagnostics.append(
                        (
                            st.level[0] if isinstance(st.level, bytes) else int(st.level),
                            st.message,
                            {kv.key: kv.value for kv in st.values},
                        )
                    )

        node.create_subscription(DiagnosticArray, DIAGNOSTICS, on_diag, 100)
        return out

    return factory
