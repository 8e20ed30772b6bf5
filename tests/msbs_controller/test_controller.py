"""Double loop, DFCF modes, safe output and the stability check."""

import math

import pytest

from msbs.control.dfcf import (
    HELD,
    STATUS_ESTOP,
    STATUS_INVALID_INPUT,
    STATUS_OK,
    ControllerSettings,
    DfcfController,
)
from msbs.loop.simulator import settings
from msbs.loop.stability import check_stable, spectral_radius


def ctl(**over: object) -> DfcfController:
    return DfcfController(ControllerSettings.from_table("paper-sim", over))


def test_restoring_sign_and_output_limit() -> None:
    c = ctl()
    # Rod short of the target (towards coil 0): it must be pushed to +x, i.e. a
    # negative current since g < 0.
    cmd = c.update(0.11, 0.0)
    assert cmd.current_reference < 0 and cmd.voltage < 0 and cmd.status == STATUS_OK
    cmd = c.update(0.02, 0.0)
    assert abs(cmd.voltage) == 110.0 and cmd.saturated


def test_integrator_does_not_wind_up_on_the_limit() -> None:
    c = ctl(k_i=1e5)
    for _ in range(2000):
        c.update(0.05, 0.0)
    assert c.loop.saturated
    assert abs(c.loop.integral) < 1e-3  # frozen while the limit holds


@pytest.mark.parametrize(
    "y,y_ok,i,i_ok",
    [
        (math.nan, True, 0.0, True),
        (0.12, False, 0.0, True),
        (0.5, True, 0.0, True),
        (-0.01, True, 0.0, True),
        (0.12, True, math.nan, True),
        (0.12, True, 0.0, False),
    ],
)
def test_bad_input_is_held_then_safe_and_spares_the_integrator(y, y_ok, i, i_ok) -> None:
    # Degrade, do not chop (issue 22): the last command is held for input_hold (20 ms =
    # 40 periods), then the safe output; before, the first bad sample gave 0 V.
    c = ctl()
    u = c.update(0.119, 0.0).voltage
    assert u != 0.0
    integral = c.loop.integral
    for n in range(1, 41):
        cmd = c.update(y, i, 0.3, y_ok, i_ok)
        assert cmd.voltage == u and cmd.degraded and not cmd.safe_output, n
        assert cmd.status == STATUS_INVALID_INPUT
    assert c.counts[HELD] == 40
    cmd = c.update(y, i, 0.3, y_ok, i_ok)
    assert cmd.voltage == 0.0 and cmd.safe_output and cmd.status == STATUS_INVALID_INPUT
    assert not cmd.degraded
    assert c.loop.integral == integral
    assert not c.update(0.119, 0.0).safe_output  # recovers on good data
    # A hold of 0 is the safe output at once.
    c = ctl(input_hold=0.0)
    c.update(0.119, 0.0)
    cmd = c.update(y, i, 0.3, y_ok, i_ok)
    assert cmd.voltage == 0.0 and cmd.safe_output and c.counts[HELD] == 0


def test_no_hold_from_a_safe_output() -> None:
    # Nothing to hold before the first good sample, nor after the hold ran out.
    c = ctl()
    cmd = c.update(math.nan, 0.0)
    assert cmd.safe_output and cmd.voltage == 0.0
    c.update(0.119, 0.0)
    c.estop()
    c.update(0.119, 0.0)
    c.rearm()
    assert c.update(math.nan, 0.0).safe_output  # the e-stop's 0 V is not held as a command


def test_estop_latches_until_rearmed() -> None:
    c = ctl()
    c.estop()
    for _ in range(3):
        cmd = c.update(0.11, 0.0)
        assert cmd.voltage == 0.0 and cmd.status == STATUS_ESTOP
    c.rearm()
    assert c.update(0.11, 0.0).voltage != 0.0


def test_compensation_modes_push_against_the_disturbance() -> None:
    # f_d > 0 pushes towards coil 0; compensation must add force towards +x: a
    # negative current change (g < 0).
    for mode in ("voltage", "current"):
        base = ctl(compensation="none").update(0.12, 0.0, 0.3)
        comp = ctl(compensation=mode).update(0.12, 0.0, 0.3)
        assert comp.voltage < base.voltage
    c = ctl(compensation="current", k_m_current=1.0)
    cmd = c.update(0.12, 0.0, 0.3)
    assert c.loop.law.gain(0.12) * cmd.compensation == pytest.approx(0.3)


def test_stability_check_accepts_the_presets_and_rejects_a_large_k_m() -> None:
    for preset, scenario in (("paper-sim", "square"), ("rig", "step")):
        for mode in ("pid", "dfcf", "dfcf-current", "leso"):
            assert check_stable(settings(preset, scenario, mode)) is None
    reason = check_stable(settings("paper-sim", "square", "dfcf", {"k_m": 105}))
    assert reason is not None and "unstable" in reason
    assert spectral_radius(settings("paper-sim", "square", "pid", {"k_d": 0})) > 1.0
