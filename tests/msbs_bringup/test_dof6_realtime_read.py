"""A real-time 6-DOF bag is read as the real-time runner judged the run
(msbs_report.report_dof6; docs/model-6dof.md Section 19): a step a topic lacks repeats the
newest one before it (the first one held, before any), the first copy of a step is its
message, as msbs_bringup.run_dof6_realtime fills its monitor's gaps; the voltages are the
ones the plant applied (state k + 1's over period k); and what the bag lacks against what
the nodes sent is counted per loop topic (sent:<topic> of their last /diagnostics).
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np

from msbs.topics import SIXDOF_COMMAND, SIXDOF_LOOP_TOPICS, SIXDOF_STATE
from msbs_bringup import run_dof6_realtime
from msbs_report.report_dof6 import applied_voltages, fill_steps, sent_and_recorded


class _Got:
    """What run_dof6_realtime._fill_gaps reads of its monitor: TOPICS and got."""

    TOPICS = (SIXDOF_STATE,)

    def __init__(self, got: dict[int, Any]) -> None:
        self.got = {SIXDOF_STATE: got}


def test_the_steps_a_topic_lacks_repeat_the_one_before_as_the_runner_fills_them() -> None:
    steps = np.array([2, 3, 5, 5, 7, 12])  # 5 twice (its first copy counts), 12 past n
    values = np.array([20.0, 30.0, 50.0, 51.0, 70.0, 120.0])
    n = 9
    filled = fill_steps({"k": steps, "v": values}, "k", n)
    assert filled["v"].tolist() == [20, 20, 20, 30, 30, 50, 50, 70, 70]
    got: dict[int, Any] = {}
    for k, v in zip(steps.tolist(), values.tolist(), strict=True):
        got.setdefault(k, v)  # the monitor keeps a step's first copy
    monitor = _Got(got)
    missed = run_dof6_realtime._fill_gaps(cast(Any, monitor), n)
    assert [monitor.got[SIXDOF_STATE][k] for k in range(n)] == filled["v"].tolist()
    assert missed == {SIXDOF_STATE: n - 4}  # steps 2, 3, 5 and 7 were held


def test_the_voltages_are_the_applied_ones_and_the_bag_is_counted_against_what_was_sent() -> None:
    v = np.arange(12.0).reshape(4, 3)  # state k's voltage: applied over period k - 1
    assert applied_voltages(v).tolist() == [v[1].tolist(), v[2].tolist(), *[v[3].tolist()] * 2]
    diag = {
        "plant": {"sent:" + SIXDOF_STATE: "100", "step": "99"},
        "controller": {"sent:" + SIXDOF_COMMAND: "98", "sent:/elsewhere": "5"},
    }
    counts = {SIXDOF_STATE: 100, SIXDOF_COMMAND: 95}
    rec = sent_and_recorded(diag, counts)
    assert set(rec) == set(SIXDOF_LOOP_TOPICS)
    assert rec[SIXDOF_STATE] == {"sent": 100, "recorded": 100, "lacking": 0}
    assert rec[SIXDOF_COMMAND] == {"sent": 98, "recorded": 95, "lacking": 3}
    unknown = [t for t in SIXDOF_LOOP_TOPICS if t not in (SIXDOF_STATE, SIXDOF_COMMAND)]
    assert all(rec[t] == {"sent": None, "recorded": 0, "lacking": None} for t in unknown)
