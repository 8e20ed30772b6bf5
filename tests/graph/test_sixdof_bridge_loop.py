"""sixdof_hardware_bridge with the 6-DOF loop: the bridge, sixdof_estimator and
sixdof_controller against the 6-DOF rig emulator in lockstep equal the offline 6-DOF loop
(`msbs sim --dof 6`'s SixDofLoop) step for step, judged by what the emulator's plant was
held at and where it ended.

An integration test (several packages' nodes), so it lives in tests/graph; the bridge
alone is tests/msbs_rig/test_sixdof_bridge.py. In-process on the conftest's private ROS
domain: the emulator in a thread, the three nodes on the test's EventsExecutor.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import pytest
from bridge_harness import (
    Applied6,
    add_node_fixture,  # noqa: F401 - the fixtures add_node, executor, spin_until
    executor_fixture,  # noqa: F401
    params_for,
    spin_until_fixture,  # noqa: F401
    write_key,
)
from rig_doubles import KEY

from msbs.sixdof.simulator import settings_6dof
from msbs.sixdof.step import SixDofLoop
from msbs_controller.sixdof_controller_node import SixDofControllerNode
from msbs_estimator.sixdof_estimator_node import SixDofEstimatorNode
from msbs_rig.emulator_dof6 import Emulator6Config, RigEmulator6
from msbs_rig.sixdof_bridge_node import SixDofBridgeNode

KEY_FILE = ""


@pytest.fixture(autouse=True, scope="module")
def key_file(tmp_path_factory: pytest.TempPathFactory) -> str:
    global KEY_FILE
    KEY_FILE = write_key(tmp_path_factory)
    return KEY_FILE


def test_lockstep_over_the_bridge_equals_the_offline_6dof_loop(
    add_node: Callable[..., Any], spin_until: Callable[..., bool]
) -> None:
    steps = 2000  # 1 s of the y step
    values = settings_6dof("paper-sim", "y-step", "dfcf", {})
    emu = RigEmulator6(
        Emulator6Config(
            scenario="y-step", port=0, host_port=9, key=KEY, mode="lockstep", lockstep_timeout=5.0
        ),
        log=lambda line: None,
    )
    applied = Applied6(emu)
    bridge = add_node(
        SixDofBridgeNode,
        key_file=KEY_FILE,
        **params_for(
            SixDofBridgeNode,
            values,
            lockstep=True,
            bind_port=0,
            rig_port=emu.address[1],
            sample_timeout=10.0,
        ),
    )
    emu.set_host(*bridge.link.address)
    add_node(SixDofEstimatorNode, **params_for(SixDofEstimatorNode, values, lockstep=True))
    add_node(SixDofControllerNode, **params_for(SixDofControllerNode, values, lockstep=True))
    t = threading.Thread(target=emu.run, kwargs={"duration": steps * 5e-4}, daemon=True)
    start = time.perf_counter()
    t.start()
    try:
        assert spin_until(lambda: not t.is_alive(), 180.0)
    finally:
        emu.stop()
        t.join(10)
        emu.close()
    wall = time.perf_counter() - start
    offline = SixDofLoop.from_values(values)
    mismatch = []
    for k in range(steps):
        p = offline.advance()
        um = emu.u_max
        expect = [min(max(v, -um), um) for v in p.command.voltages]
        if applied.by_step.get(k) != tuple(expect):
            mismatch.append(k)
    print(f"\n6-DOF bridge lockstep: {steps} steps in {wall:.1f} s wall, {mismatch[:5]}")
    assert emu.plant.k == steps and emu.counters.lockstep_timeouts == 0
    assert not mismatch, mismatch[:10]  # every step's ten voltages, bit for bit
    assert emu.plant.pose == offline.plant.pose  # the true pose at the end, bit for bit
    assert emu.plant.in_gap and abs(emu.plant.pose[1]) < 1e-3
    assert bridge.link.consistent() and bridge.loop_errors == 0
