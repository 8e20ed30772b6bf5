"""The 6-DOF estimator node's start-up warm-up (msbs.sixdof.warmup through
sixdof_estimator_node.warmed_estimator): the estimator it returns estimates exactly as an
unwarmed one, bit for bit, and computes no new K node at the rest or hover pose."""

from __future__ import annotations

import random

from msbs.params import Value
from msbs_estimator.sixdof_estimator_node import (
    SixDofEstimatorNode,
    build_estimator,
    warmed_estimator,
)


def _values() -> dict[str, Value]:
    v = SixDofEstimatorNode.TABLE.defaults("rig")
    v["control_period"] = 0.001
    v["estimate_axes"] = "all"
    return v


def test_the_warmed_estimator_estimates_bit_for_bit_as_a_cold_one() -> None:
    v = _values()
    cold, warm = build_estimator(v), warmed_estimator(v)
    assert warm.table.nodes == 0
    rng = random.Random(3)
    x = float(warm.table.origin[0])
    for k in range(200):
        z = -0.005 if k < 100 else 0.0
        pose = [x + rng.gauss(0, 2e-5), rng.gauss(0, 2e-5), z, 0.0, 0.0]
        cur = [rng.uniform(-6.0, 6.0) for _ in range(10)]
        assert warm.update(pose, cur) == cold.update(pose, cur), k
    # Taken from the warm-up, not computed: the count and the condition are the run's.
    assert warm.table.nodes == cold.table.nodes
    assert warm.table.condition_max == cold.table.condition_max
