"""Issue 22, item 3, the estimator node: its core's refusals (a position outside the gap,
a re-initialisation after a gap in the sample index) reach the estimate's valid flag and
are counted and named in the node's diagnostics, across estimator rebuilds."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from types import SimpleNamespace
from typing import Any

import pytest


@pytest.fixture
def fed(ros_context: Any) -> Iterator[tuple[Any, Callable[[int, float], Any]]]:
    """An estimator node (real time, estimate_window 5 ms = 10 periods) and `sample(k,
    y)`: hand it current k (1 A) and position k (y) as its inputs' records (the wire
    codec's flat fields), as its reader would on arrival; returns its estimator."""
    import msbs_graph as graph
    from msbs_estimator.estimator_node import EstimatorNode

    est = EstimatorNode(
        context=ros_context,
        parameter_overrides=graph.overrides({"preset": "paper-sim", "estimate_window": 0.005}),
    )

    def sample(k: int, y: float) -> Any:
        est._on_current(SimpleNamespace(sample_index=k, current=1.0, valid=True))
        est._on_position(
            SimpleNamespace(sample_index=k, position=y, valid=True, stamp_sec=0, stamp_nanosec=0)
        )
        assert est.done_k == k
        return est.est

    try:
        yield est, sample
    finally:
        est.destroy_node()


def test_refusals_reach_the_flag_and_the_diagnostics(fed: Any) -> None:
    from rclpy.parameter import Parameter

    from msbs_graph.loop_node import OK, WARN

    est, sample = fed
    for k in range(10):
        assert sample(k, 0.12).valid
    level, _, fields = est.report()
    assert level == OK and fields["out_of_range_positions"] == 0
    assert fields["force_bound"] == pytest.approx(4.53, abs=0.01)

    # Issue 22: a 0.5 m position was taken (a valid 10.7 N estimate): now it is none.
    e = sample(10, 0.5)
    assert not e.valid and e.disturbance == pytest.approx(-0.0453, abs=1e-3)
    level, text, fields = est.report()
    assert level == WARN and "1 positions outside the gap" in text
    assert fields["out_of_range_positions"] == 1 and fields["estimator_reinits"] == 0
    assert "0.5 m outside the gap (0, 0.24) m" in fields["last_refusal"]
    assert sample(11, 0.12).valid

    # 300 samples that never came (the CCD frozen 150 ms): re-initialised, invalid for
    # the 10-period window, then valid again.
    for k in range(312, 322):
        assert not sample(k, 0.121).valid, k
    assert sample(322, 0.121).valid
    level, text, fields = est.report()
    assert level == WARN and "1 re-initialisations" in text
    assert "no valid sample for 300 periods" in text
    assert fields["estimator_reinits"] == 1 and fields["settling_samples"] == 10
    assert fields["skipped_samples"] == 300

    # A rebuild (any estimator parameter) keeps the node's counts.
    r = est.set_parameters([Parameter("estimate_rate_limit", value=5000.0)])[0]
    assert r.successful, r.reason
    assert est.est.counts["reinits"] == 0
    assert sample(323, 0.121).valid
    level, _, fields = est.report()
    assert level == OK and fields["estimator_reinits"] == 1
    assert fields["out_of_range_positions"] == 1
