"""Issue 22, item 3, controller side: the compensation has a bound of its own (a term
beyond it is not applied, flagged on the Command and counted), and a position outside
the gap is counted as such (the safe output, as before)."""

from __future__ import annotations

import math

import pytest

from msbs.control import dfcf
from msbs.control.dfcf import (
    COMPENSATION_REFUSED,
    OUT_OF_RANGE,
    STATUS_INVALID_INPUT,
    STATUS_OK,
    ControllerSettings,
    DfcfController,
)
from msbs.loop import simulator


def twins(mode: str, preset: str = "paper-sim") -> tuple[DfcfController, DfcfController]:
    s = ControllerSettings.from_table(preset, {"compensation": mode})
    return DfcfController(s), DfcfController(s)


@pytest.mark.parametrize("mode", ["voltage", "current"])
@pytest.mark.parametrize("f_hat", [1e6, -1e6, math.inf, math.nan])
def test_an_estimate_beyond_belief_is_not_applied(mode: str, f_hat: float) -> None:
    # Issue 22: a valid-flagged 1e6 N estimate asked 9e7 V, clamped to -110 V for 55-114
    # steps (17-44 mm off). Refused, the cycle is the PID baseline's, to the bit.
    ctl, pid = twins(mode)
    ys = [0.12 + 1e-4 * math.sin(k / 7.0) for k in range(60)]
    for k, y in enumerate(ys):
        bad = k % 3 == 0
        c = ctl.update(y, 0.5, f_hat if bad else 0.0)
        p = pid.update(y, 0.5, 0.0)
        assert c.status == STATUS_OK and not c.safe_output
        assert c.compensation_refused == bad and c.compensation == 0.0
        assert (c.voltage, c.current_reference) == (p.voltage, p.current_reference)
        assert abs(c.voltage) < 110.0
    assert ctl.counts[COMPENSATION_REFUSED] == 20 and ctl.counts[OUT_OF_RANGE] == 0
    if math.isfinite(f_hat):
        assert "beyond its" in ctl.refusal and "not applied" in ctl.refusal
        assert abs(ctl.refused) > 1e6
    else:
        assert "non-finite estimate" in ctl.refusal and math.isnan(ctl.refused)


@pytest.mark.parametrize(
    ("mode", "limit"),
    [("voltage", "compensation_limit"), ("current", "compensation_current_limit")],
)
def test_the_bound_is_where_the_parameter_puts_it(mode: str, limit: str) -> None:
    s = ControllerSettings.from_table("paper-sim", {"compensation": mode, limit: 50.0})
    ctl = DfcfController(s)
    y = 0.12
    # The estimate whose compensation term is exactly 50 (V: k_m f; A: k_m' f / g).
    per_newton = s.k_m if mode == "voltage" else s.k_m_current / abs(ctl.loop.law.gain(y))
    at = 50.0 / per_newton
    c = ctl.update(y, 0.0, at * (1 - 1e-9))
    assert not c.compensation_refused and abs(c.compensation) == pytest.approx(50.0)
    c = ctl.update(y, 0.0, -at * (1 - 1e-9))
    assert not c.compensation_refused and abs(c.compensation) == pytest.approx(50.0)
    c = ctl.update(y, 0.0, at * (1 + 1e-9))
    assert c.compensation_refused and c.compensation == 0.0
    assert ctl.counts[COMPENSATION_REFUSED] == 1
    unit = "V" if mode == "voltage" else "A"
    assert f"beyond its 50 {unit} bound" in ctl.refusal


def test_no_compensation_no_bound() -> None:
    ctl, _ = twins("none")
    c = ctl.update(0.12, 0.0, 1e6)
    assert not c.compensation_refused and ctl.counts[COMPENSATION_REFUSED] == 0


def test_a_position_outside_the_gap_is_counted_and_named() -> None:
    ctl, _ = twins("voltage")
    for y in (0.5, -0.001, 0.24):
        c = ctl.update(y, 0.0, 0.1)
        assert c.safe_output and c.status == STATUS_INVALID_INPUT
        assert not c.compensation_refused
    assert ctl.counts[OUT_OF_RANGE] == 3
    assert ctl.refusal == "position 0.24 m outside the gap (0, 0.24) m"
    for y, y_ok in ((math.nan, True), (math.inf, True), (0.5, False)):  # invalid, not out
        assert ctl.update(y, 0.0, 0.1, y_valid=y_ok).status == STATUS_INVALID_INPUT
    assert ctl.counts[OUT_OF_RANGE] == 3
    assert not ctl.update(0.12, 0.0, 0.1).safe_output


def test_a_refusal_is_cleared_by_the_safe_output() -> None:
    ctl, _ = twins("voltage")
    assert ctl.update(0.12, 0.0, 1e6).compensation_refused
    assert not ctl.safe(dfcf.STATUS_STALE_INPUT).compensation_refused


@pytest.mark.parametrize(
    ("preset", "controller", "over", "peak"),
    [
        ("paper-sim", "dfcf", {"k_m": 105.0}, 215.0),  # Fig. 8, the largest of all
        ("paper-sim", "dfcf-current", {}, 17.0),
        ("rig", "dfcf-current", {}, 17.0),
        ("paper-sim", "leso", {}, 10.0),
    ],
)
def test_the_bounds_are_far_from_the_presets_runs(
    preset: str, controller: str, over: dict[str, object], peak: float
) -> None:
    # Measured over every scenario and controller of `msbs sim` (10 s): the largest
    # terms are 215 V (Fig. 8, k_m = 105 V/N) and 17 A; random loads give the peak here.
    v = simulator.settings(preset, "random" if not over else "square", controller, over)
    s = ControllerSettings.from_values(v)
    ctl = DfcfController(s)
    res = simulator.simulate(v, 5.0)
    assert res.held_in_gap
    comp = []
    f_prev = 0.0
    for y, i, f in zip(res.y, res.current_measured, res.f_hat, strict=True):
        c = ctl.update(y, i, f_prev)
        comp.append(abs(c.compensation))
        assert not c.compensation_refused
        f_prev = f
    limit = s.compensation_limit if s.compensation == "voltage" else s.compensation_current_limit
    assert max(comp) < peak < 0.5 * limit
