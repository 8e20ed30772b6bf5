"""The 6-DOF controller node's start-up warm-up (msbs.sixdof.warmup through
sixdof_controller_node.warmed_controller): the controller it returns answers exactly as an
unwarmed one, bit for bit, and its first sample at the rest pose computes nothing new (the
cold first samples, answered 2.5-3.1 ms late at 1 kHz, kicked the rod off its support)."""

from __future__ import annotations

import random

import pytest

from msbs.params import Value
from msbs.sixdof import table
from msbs_controller.sixdof_controller_node import (
    SixDofControllerNode,
    build_controller,
    warmed_controller,
)


def _values(preset: str, lift_time: float) -> dict[str, Value]:
    v = SixDofControllerNode.TABLE.defaults(preset)
    v["control_period"] = 0.001
    v["lift_time"] = lift_time
    return v


def _samples(v: dict[str, Value], n: int) -> list[tuple[list[float], list[float]]]:
    """Poses near the rest pose (5 mm below the x target) then near hover, with currents."""
    rng = random.Random(7)
    x = float(v["target"])  # type: ignore[arg-type]
    out = []
    for k in range(n):
        z = -0.005 if k < n // 2 else 0.0
        pose = [x + rng.gauss(0, 2e-5), rng.gauss(0, 2e-5), z + rng.gauss(0, 2e-5)]
        pose += [rng.gauss(0, 2e-4), rng.gauss(0, 2e-4)]
        out.append((pose, [rng.uniform(-6.0, 6.0) for _ in range(10)]))
    return out


@pytest.mark.parametrize(("preset", "lift_time"), [("rig", 1.0), ("rig", 0.0), ("paper-sim", 0.0)])
def test_the_warmed_controller_answers_bit_for_bit_as_a_cold_one(
    preset: str, lift_time: float
) -> None:
    v = _values(preset, lift_time)
    cold, warm = build_controller(v), warmed_controller(v)
    # Nothing of the warm-up counts (unmet demands, safe outputs, refusals) is kept.
    assert warm.counts == dict.fromkeys(cold.counts, 0) and warm.refusal == ""
    for j, (pose, cur) in enumerate(_samples(v, 200)):
        est = [1e-3 * j, 0.0, 0.0, 0.0, 0.0]
        a = cold.update(pose, cur, est)
        a_out = (list(a.voltages), list(a.current_refs), list(a.demand), a.unmet, a.status)
        b = warm.update(pose, cur, est)
        assert (list(b.voltages), list(b.current_refs), list(b.demand), b.unmet, b.status) == (
            a_out
        ), j
    assert [lp.integral for lp in warm.loops] == [lp.integral for lp in cold.loops]
    # The table reports the nodes this run used, as a cold one (the run's diagnostics).
    assert warm.table.nodes == cold.table.nodes
    assert warm.table.condition_max == cold.table.condition_max


def test_the_warmed_controller_computes_no_node_at_the_rest_or_hover_pose(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    v = _values("rig", 1.0)
    warm = warmed_controller(v)
    entries = len(warm.alloc_table.entries)
    assert warm.table.nodes == 0 and entries > 0

    def computed(*_args: object) -> None:
        raise AssertionError("a K node was computed on a sample")

    monkeypatch.setattr(table, "matrices", computed)  # the exact model, per node
    x = float(v["target"])  # type: ignore[arg-type]
    for pose in ([x, 0.0, -0.005, 0.0, 0.0], [x, 0.0, 0.0, 0.0, 0.0]):
        warm.update(pose, [0.0] * 10)
    assert warm.table.nodes == 2 and len(warm.alloc_table.entries) == entries
    assert warm.reference is not None and warm.reference.k == 2  # the run's own count
