"""The plant side's coil guard (msbs.runtime.coil_guard): writer binding, watchdog, latch."""

from __future__ import annotations

import numpy as np
import pytest

from msbs.params import ParamError
from msbs.runtime.coil_guard import (
    ESTOP,
    FRESH,
    HELD,
    IDLE,
    RAMP,
    STATUS_ESTOP,
    STATUS_INVALID_INPUT,
    STATUS_STALE_INPUT,
    CoilGuard,
    GuardSettings,
    writer_identity,
    writer_node,
)

DT = 0.0005
MS = 1_000_000  # ns
CTL = "/controller#100-aaaa"


def guard(**overrides: object) -> CoilGuard:
    return CoilGuard(GuardSettings.from_table("paper-sim", overrides))


def test_identity_names_the_node_and_differs_per_call() -> None:
    a, b = writer_identity("/controller"), writer_identity("/controller")
    assert a != b
    assert writer_node(a) == "/controller" and writer_node("") == ""


def test_fresh_command_is_applied_and_idle_before_any() -> None:
    g = guard()
    assert g.voltage(0) == 0.0 and g.state == IDLE
    assert g.offer(CTL, 1, 3.5, 0, 0) == ""
    assert g.voltage(1) == 3.5 and g.state == FRESH
    assert g.degraded_steps == 0 and g.safe_steps == 0


def test_a_late_command_is_held_within_the_bound_then_ramps_and_latches() -> None:
    g = guard(command_hold=0.005, safe_ramp=0.002)  # 10 steps held, 4 ramping
    g.offer(CTL, 0, 8.0, 0, 0)
    assert g.voltage(0) == 8.0
    held = [g.voltage(k) for k in range(1, 11)]
    assert held == [8.0] * 10 and g.state == HELD and g.degraded_steps == 10
    ramp = [g.voltage(k) for k in range(11, 15)]
    assert g.watchdog_trips == 1
    assert ramp == pytest.approx([6.4, 4.8, 3.2, 1.6])  # linear, never a step to 0 V
    assert all(0.0 < u < 8.0 for u in ramp)
    assert g.voltage(15) == 0.0 and g.state == ESTOP and g.estopped
    assert "command watchdog" in g.estop_reason
    # The controller comes back: its commands are held, not applied, until a re-arm.
    g.offer(CTL, 16, 5.0, 0, 20 * MS)
    assert g.voltage(16) == 0.0 and g.held_commands == 1
    assert g.safe_steps == 4 + 2  # the ramp and every latched step


def test_zero_ramp_goes_to_zero_volts_after_the_hold() -> None:
    g = guard(command_hold=0.001, safe_ramp=0.0)
    g.offer(CTL, 0, -4.0, 0, 0)
    assert [g.voltage(k) for k in range(0, 4)] == [-4.0, -4.0, -4.0, 0.0]
    assert g.estopped


def test_lockstep_order_is_always_fresh() -> None:
    g = guard()
    for k in range(100):
        g.offer(CTL, k, float(k), 0, k * MS)
        assert g.voltage(k) == float(k) and g.state == FRESH
    assert g.degraded_steps == 0 and g.watchdog_trips == 0


def test_a_second_writer_is_refused_counted_and_named() -> None:
    g = guard()
    g.offer(CTL, 0, 1.0, 0, 0)
    rogue = "/controller#200-bbbb"
    why = g.offer(rogue, 0, 110.0, 0, MS)
    assert "second writer" in why and rogue in why
    assert g.voltage(0) == 1.0
    assert g.offer("", 1, 110.0, 0, MS).startswith("a command with no writer identity")
    assert g.offer("/intruder#1-cc", 1, 110.0, 0, MS) == "a command from /intruder, not /controller"
    assert g.refused_commands == 3
    assert g.refused_by == {rogue: 1, "<no identity>": 1, "/intruder#1-cc": 1}
    assert rogue in str(g.fields()["refused_writers"])


def test_a_writers_commands_never_received_are_counted_from_its_sequence_numbers() -> None:
    # A second writer whose first 4 commands went out before the plant's reader matched it,
    # and whose 7th was lost on the way: 4 + 1 unseen; the 7th arriving late after all
    # takes one back. Its whole stream is refused plus unseen, none of it applied.
    g = guard()
    g.offer(CTL, 0, 1.0, 0, 0, seq=1)
    rogue = "/intruder#2-dd"
    for seq in (5, 6, 8):
        assert g.offer(rogue, 0, 110.0, 0, MS, seq=seq)
    assert g.unseen_by == {rogue: 5}
    assert g.offer(rogue, 0, 110.0, 0, MS, seq=7)
    assert g.unseen_by == {rogue: 4} and g.refused_by == {rogue: 4}
    f = g.fields()
    assert f["refused_unseen"] == 4 and f["unseen_commands"] == 4
    assert f"{rogue} (4, 4 more never received)" in str(f["refused_writers"])
    assert g.voltage(0) == 1.0
    # The bound controller's own lost commands count as unseen, not as refused.
    g.offer(CTL, 1, 1.0, 0, 2 * MS, seq=3)
    assert g.fields()["unseen_commands"] == 5 and g.fields()["refused_unseen"] == 4


def test_rogue_refused_while_estopped_too() -> None:
    g = guard()
    g.offer(CTL, 0, 1.0, 0, 0)
    g.estop("~/estop service")
    assert g.offer("/controller#9-dd", 1, 30.0, 0, MS) != ""
    assert g.voltage(1) == 0.0


def test_a_restarted_controller_rebinds_after_silence_but_never_unlatches() -> None:
    g = guard(command_hold=0.025)
    g.offer(CTL, 0, 1.0, STATUS_ESTOP, 0)  # the controller's e-stop latches the plant
    assert g.estopped and g.estop_reason == "the controller's e-stop"
    new = "/controller#101-eeee"
    assert g.offer(new, 5, 110.0, 0, 10 * MS) != ""  # the old one spoke 10 ms ago
    assert g.offer(new, 60, 110.0, 0, 30 * MS) == ""  # silent for 30 ms: rebinds
    assert g.bound == new and g.rebinds == 1
    assert g.voltage(60) == 0.0 and g.estopped  # still latched: no 110 V


def test_rearm_is_refused_without_a_live_healthy_controller() -> None:
    g = guard()
    g.estop("~/estop service")
    assert "no controller" in g.rearm(0)
    g.offer(CTL, 3, 2.0, STATUS_STALE_INPUT, 0)
    assert "stale or invalid" in g.rearm(MS)
    g.offer(CTL, 4, 2.0, 0, 2 * MS)
    assert "is it running" in g.rearm(2 * MS + 600 * MS)
    assert g.rearm(3 * MS) == "" and not g.estopped
    assert g.voltage(5) == 0.0 and g.state == IDLE  # held commands are not replayed
    g.offer(CTL, 5, 2.5, 0, 4 * MS)
    assert g.voltage(5) == 2.5


def test_an_older_command_never_replaces_a_newer_one() -> None:
    g = guard()
    g.offer(CTL, 7, 1.0, 0, 0)
    g.offer(CTL, 6, 99.0, 0, 0)
    assert g.voltage(7) == 1.0


def test_ramp_state_reported_in_fields() -> None:
    g = guard(command_hold=0.0005, safe_ramp=0.01)
    g.offer(CTL, 0, 2.0, 0, 0)
    g.voltage(0)
    g.voltage(1)
    g.voltage(2)
    f = g.fields()
    assert f["coil"] == RAMP and f["watchdog_trips"] == 1 and f["bound_writer"] == CTL


def test_parameters_are_checked() -> None:
    with pytest.raises(ParamError, match="command_hold"):
        GuardSettings.from_table("paper-sim", {"command_hold": -1.0})


def test_steps_on_the_controllers_safe_output_are_counted() -> None:
    g = guard()
    g.offer(CTL, 0, 0.0, STATUS_STALE_INPUT, 0)
    g.voltage(0)
    g.voltage(1)
    g.offer(CTL, 2, 1.0, 0, MS)
    g.voltage(2)
    assert g.safe_output_steps == 2 and g.safe_steps == 0


def test_a_held_answer_to_an_invalid_sample_is_no_safe_output() -> None:
    # The controller's input_hold: invalid status, the last voltage, safe_output false.
    g = guard()
    g.offer(CTL, 0, 3.0, STATUS_INVALID_INPUT, 0, safe_output=False)
    assert g.voltage(0) == 3.0 and g.safe_output_steps == 0
    g.offer(CTL, 1, 0.0, STATUS_INVALID_INPUT, 0, safe_output=True)
    g.voltage(1)
    assert g.safe_output_steps == 1


def test_release_clears_the_latch_without_the_checks_and_replays_nothing() -> None:
    """The rig emulator's REARM: no live-controller check (the host made it), and as
    after rearm() the commands held while latched are not applied."""
    g = guard(command_hold=0.001, safe_ramp=0.0)
    g.offer(CTL, 0, 3.0, 0, 0)
    assert [g.voltage(k) for k in range(4)] == [3.0, 3.0, 3.0, 0.0] and g.estopped
    g.offer(CTL, 4, 7.0, 0, 900 * MS)
    assert g.held_commands == 1
    assert "is it running" in g.rearm(2000 * MS)  # rearm() would refuse: silent 1.1 s
    g.release()
    assert not g.estopped and g.estop_reason == "" and g.voltage(5) == 0.0 and g.state == IDLE
    g.offer(CTL, 6, 2.0, 0, 2000 * MS)
    assert g.voltage(6) == 2.0 and g.state == FRESH
    g.release()  # not latched: nothing changes
    assert g.voltage(7) == 2.0 and g.state == HELD


def test_configure_changes_the_bounds_and_resync_restarts_the_count() -> None:
    g = guard(command_hold=0.005)
    g.offer(CTL, 100, 1.0, 0, 0)
    g.configure(GuardSettings.from_table("paper-sim", {"command_hold": 0.001}))
    assert g.hold_steps == 2
    g.resync()
    assert g.voltage(3) == 0.0 and g.state == IDLE  # no age from the old step count
    g.offer(CTL, 3, 2.0, 0, MS)
    assert g.voltage(3) == 2.0


# ------------------------------------------------------------------ ten coils at once
COILS = 10


def guard10(**overrides: object) -> CoilGuard[np.ndarray]:
    return CoilGuard(GuardSettings.from_table("paper-sim", overrides), np.zeros(COILS))


def test_a_float_guard_still_gives_floats() -> None:
    g = guard(command_hold=0.001, safe_ramp=0.0)
    assert type(g.voltage(0)) is float  # idle
    g.offer(CTL, 0, 2.0, 0, 0)
    assert [type(g.voltage(k)) for k in range(4)] == [float] * 4 and g.estopped


def test_ten_coils_are_held_ramped_together_and_latched_to_all_zeros() -> None:
    g = guard10(command_hold=0.005, safe_ramp=0.002)  # 10 steps held, 4 ramping
    idle = g.voltage(0)
    assert idle.shape == (COILS,) and not idle.any() and g.state == IDLE
    u = np.linspace(-50.0, 40.0, COILS)
    assert g.offer(CTL, 0, u, 0, 0) == ""
    assert np.array_equal(g.voltage(0), u) and g.state == FRESH
    for k in range(1, 11):  # every coil held at its own voltage
        assert np.array_equal(g.voltage(k), u) and g.state == HELD
    assert g.degraded_steps == 10
    ramp = np.array([g.voltage(k) for k in range(11, 15)])
    assert g.watchdog_trips == 1 and g.state == RAMP
    # Linear to 0 V, every coil by the same factor (its sign kept): never a step.
    np.testing.assert_allclose(ramp, np.outer([0.8, 0.6, 0.4, 0.2], u))
    latched = g.voltage(15)
    assert latched.shape == (COILS,) and not latched.any() and g.state == ESTOP
    assert g.estopped and "command watchdog" in g.estop_reason
    assert g.safe_steps == 4 + 1
    # The controller comes back: held, never applied, until a re-arm.
    g.offer(CTL, 16, u, 0, 20 * MS)
    assert not g.voltage(16).any() and g.held_commands == 1


def test_ten_coils_a_zero_ramp_and_an_estop_give_all_zeros() -> None:
    g = guard10(command_hold=0.001, safe_ramp=0.0)
    u = np.full(COILS, -4.0)
    g.offer(CTL, 0, u, 0, 0)
    got = [g.voltage(k) for k in range(4)]
    assert [float(v.sum()) for v in got] == [-40.0, -40.0, -40.0, 0.0] and g.estopped
    g = guard10()
    g.offer(CTL, 0, u, 0, 0)
    g.estop("~/estop service")
    assert not g.voltage(0).any() and g.state == ESTOP


def test_ten_coils_the_zeros_given_are_a_fresh_array_each_time() -> None:
    g = guard10()
    first = g.voltage(0)
    first += 7.0  # a caller that changes what it got cannot energise the next step
    assert not g.voltage(1).any()


def test_ten_coils_a_second_writer_is_refused_and_lockstep_is_fresh() -> None:
    g = guard10()
    for k in range(20):
        u = np.full(COILS, float(k))
        assert g.offer(CTL, k, u, 0, k * MS) == ""
        assert "second writer" in g.offer("/controller#9-bb", k, np.full(COILS, 110.0), 0, 0)
        assert g.voltage(k) is u and g.state == FRESH  # exactly what was commanded
    assert g.refused_by == {"/controller#9-bb": 20} and g.degraded_steps == 0
