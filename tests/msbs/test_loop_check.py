"""Issue 12, the pure side: one whole-loop check with the values every node has
(msbs.loop.check.LoopCheck: the spectral radius of the linearised loop, msbs.loop.stability,
with the plant's, the estimator's and the controller's own values), the target's and the periods'
checks, the hardware's ranges, and the start-up rule of LoopGuard (the newcomer refuses,
an older node reports). The nodes' side is tests/graph/test_loop_safety.py."""

from __future__ import annotations

from typing import Any

import pytest

from msbs.control.params import CONTROLLER_PARAMS
from msbs.estimation.params import ESTIMATOR_PARAMS
from msbs.loop import check as loop_check
from msbs.loop.check import CONTROLLER, ESTIMATOR, PLANT, LoopCheck, LoopGuard
from msbs.loop.simulator import settings
from msbs.params import LOOP_PARAMS, PLANT_PARAMS, ParamError


def values(preset: str, controller: str, table: Any, **over: object) -> dict[str, Any]:
    """A node's values: its table's names from `msbs sim`'s settings for that mode."""
    s = settings(preset, "square", controller, over)
    return {n: s[n] for n in table.names()}


@pytest.mark.parametrize(
    ("name", "value", "rho"), [("turns", 2000, 1.2253), ("h", 0.01, 1.0017), ("mass", 0.01, 1.0009)]
)
def test_the_estimators_own_values_enter_the_check(name: str, value: object, rho: float) -> None:
    # Issue 12: these estimator values were accepted; with the controller's and the
    # plant's values at the preset, the loop's spectral radius is above 1.
    lc = LoopCheck("paper-sim", ESTIMATOR)
    lc.update(CONTROLLER, values("paper-sim", "dfcf", CONTROLLER_PARAMS))
    est = values("paper-sim", "dfcf", ESTIMATOR_PARAMS)
    assert lc.check(est) is None
    reason = lc.check({**est, name: value})
    assert reason is not None and f"spectral radius {rho:.4f}" in reason


def test_nothing_is_judged_before_the_controller_reports() -> None:
    lc = LoopCheck("paper-sim", ESTIMATOR)
    assert not lc.complete({}) and lc.check({"turns": 2000, "control_period": 0.0005}) is None


def test_leso_is_checked_with_the_estimators_real_values() -> None:
    # `msbs run --controller leso`: the controller's k_c = 30 with current compensation
    # is unstable with the TD the old check assumed, stable with the LESO that runs.
    ctl = values("paper-sim", "leso", CONTROLLER_PARAMS)
    lc = LoopCheck("paper-sim", CONTROLLER)
    assert lc.check(ctl) is None  # the estimator unknown: no estimate is used (PID)
    lc.update(ESTIMATOR, values("paper-sim", "leso", ESTIMATOR_PARAMS))
    assert lc.complete(ctl) and lc.check(ctl) is None
    lc.update(ESTIMATOR, values("paper-sim", "dfcf", ESTIMATOR_PARAMS))  # a TD instead
    assert "unstable" in (lc.check(ctl) or "")


def test_the_plants_reported_physics_and_the_period_are_checked() -> None:
    ctl = values("paper-sim", "dfcf", CONTROLLER_PARAMS)
    lc = LoopCheck("paper-sim", CONTROLLER)
    lc.update(ESTIMATOR, values("paper-sim", "dfcf", ESTIMATOR_PARAMS))
    assert lc.check(ctl) is None
    lc.update(PLANT, values("paper-sim", "dfcf", PLANT_PARAMS, turns=2000))
    assert "unstable" in (lc.check(ctl) or "")
    lc.update(PLANT, values("paper-sim", "dfcf", PLANT_PARAMS, control_period=0.001))
    assert "different control periods" in (lc.check(ctl) or "")


def test_the_target_keeps_the_rod_between_the_coils() -> None:
    lc = LoopCheck("paper-sim", CONTROLLER)
    ctl = values("paper-sim", "pid", CONTROLLER_PARAMS)
    # The gap ends at 0.24 m; half the 0.096 m rod must stay inside it.
    for target, ok in (
        (0.2399, False),
        (0.193, False),
        (0.192, True),
        (0.048, True),
        (0.047, False),
    ):
        reason = lc.check({**ctl, "target": target})
        assert (reason is None) == ok, (target, reason)


def test_parameter_ranges_come_from_the_hardware() -> None:
    assert PLANT_PARAMS["u_max"].hi == 110.0 and CONTROLLER_PARAMS["u_max"].hi == 110.0
    with pytest.raises(ParamError):
        PLANT_PARAMS["u_max"].check(1000.0)
    with pytest.raises(ParamError):
        LOOP_PARAMS["stale_timeout"].check(1000.0)
    LOOP_PARAMS["stale_timeout"].check(3.0)


def test_start_up_rule_the_newcomer_refuses_an_older_node_reports() -> None:
    ctl = values("paper-sim", "dfcf", CONTROLLER_PARAMS)
    bad_est = values("paper-sim", "dfcf", ESTIMATOR_PARAMS, turns=2000)
    # The estimator starts after the controller: it refuses.
    g = LoopGuard("paper-sim", ESTIMATOR, started_ns=2)
    assert g.start(bad_est) is None and g.state == loop_check.PENDING
    g.update(CONTROLLER, ctl, started_ns=1)
    assert g.review(bad_est) == loop_check.REFUSE and "unstable" in (g.reason or "")
    # The controller, older and confirmed: the loop is unsafe (it uses no estimate).
    c = LoopGuard("paper-sim", CONTROLLER, started_ns=1)
    assert c.start(ctl) is None and c.state == loop_check.PENDING  # estimator unknown
    c.update(ESTIMATOR, values("paper-sim", "dfcf", ESTIMATOR_PARAMS), started_ns=0)
    assert c.review(ctl) == loop_check.OK and c.confirmed
    c.update(ESTIMATOR, bad_est, started_ns=2)
    assert c.review(ctl) == loop_check.UNSAFE
    assert "disturbance_estimator" in (c.reason or "")
    # An unstable PID is refused at once, whatever else is known.
    assert "unstable" in (LoopGuard("paper-sim", CONTROLLER, 0).start({**ctl, "k_d": 0.0}) or "")


def test_the_sixdof_guard_keeps_the_same_start_up_rule() -> None:
    # msbs.sixdof.loop_check.SixDofLoopGuard shares LoopGuard's rule (StartupRule): the
    # newcomer refuses, an older confirmed node reports UNSAFE, allow_unstable keeps it.
    from msbs.sixdof import loop_check as six

    est = six.TABLES[six.ESTIMATOR].defaults("paper-sim")
    ctl = six.TABLES[six.CONTROLLER].defaults("paper-sim")
    bad_ctl = {**ctl, "lateral_k_d": 0.0}  # z unstable (docs/model-6dof.md, Section 16)
    e = six.SixDofLoopGuard("paper-sim", six.ESTIMATOR, started_ns=2)
    assert e.start(est) is None and e.state == loop_check.PENDING  # the controller unknown
    e.update(six.CONTROLLER, bad_ctl, started_ns=1)
    assert e.review(est) == loop_check.REFUSE
    assert (e.reason or "").startswith("with the values of sixdof_controller: ")
    old = six.SixDofLoopGuard("paper-sim", six.ESTIMATOR, started_ns=0)
    old.update(six.CONTROLLER, ctl, started_ns=1)
    assert old.start(est) is None and old.confirmed and old.state == loop_check.OK
    old.update(six.CONTROLLER, bad_ctl, started_ns=1)
    assert old.review(est) == loop_check.UNSAFE
    c = six.SixDofLoopGuard("paper-sim", six.CONTROLLER, started_ns=0)
    assert c.start(bad_ctl) is not None  # refused at once: the defaults stand in
    kept = six.SixDofLoopGuard("paper-sim", six.CONTROLLER, started_ns=0)
    assert kept.start({**bad_ctl, "allow_unstable": True}) is None
    assert kept.state == loop_check.OK and kept.reason is not None  # kept, and warned
