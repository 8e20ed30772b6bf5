"""msbs_graph.lockstep_watch: a stalled lockstep plant counts a timeout, notes it and resends
the steps its Stepper names; progress, or a node busy on its own, is no timeout."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rclpy.clock import Clock, ClockType

from msbs.loop.lockstep import Stepper
from msbs_graph.lockstep_watch import LockstepWatch


class _Node:
    """What the watch uses of a LoopNode: a real rclpy node's timers, values and notes."""

    def __init__(self, node: Any) -> None:
        self.ros = node
        self.values = {"lockstep_timeout": 0.01}
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.notes: list[tuple[str, object, str]] = []

    def create_timer(self, period: float, callback: Callable[[], None], clock: Any) -> Any:
        return self.ros.create_timer(period, callback, clock=clock)

    def destroy_timer(self, timer: Any) -> bool:
        return bool(self.ros.destroy_timer(timer))

    def note(self, key: str, value: object, text: str, *level: object) -> None:
        self.notes.append((key, value, text))


def test_a_stall_resends_the_stuck_steps_and_progress_or_waiting_does_not(
    make_node: Callable[..., Any], spin_until: Callable[..., bool]
) -> None:
    node = _Node(make_node("lockstep_watch_part"))
    stepper = Stepper()
    stepper.advance()
    stepper.advance()  # waiting on step 2
    done = [5]
    busy = [False]
    resent: list[int] = []
    watch = LockstepWatch(
        node,  # duck-typed: what the watch uses of a LoopNode
        stepper,
        step=lambda: stepper.k,
        progress=lambda: done[0],
        resend=resent.append,
        waiting=lambda: busy[0],
    )
    assert not watch.armed
    watch.arm()
    assert watch.armed
    # The first check sees new progress (5 steps since 0): running, nothing resent.
    assert spin_until(lambda: len(node.notes) >= 1)
    assert node.notes[0] == ("lockstep_wait", None, "lockstep: running again at step 2")
    # No progress: a timeout, noted with the step, and steps 1 and 2 sent again.
    assert spin_until(lambda: watch.timeouts >= 1)
    assert resent[:2] == [1, 2] and stepper.resends >= 1
    key, _, text = next(n for n in node.notes if n[1] == 2)
    assert key == "lockstep_wait" and "no command for step 2 within 0.01 s" in text
    assert "resending steps 1, 2" in text
    # Busy on its own (a command held back): no timeout however long it lasts.
    busy[0] = True
    seen = watch.timeouts
    count = len(node.notes)
    assert spin_until(lambda: len(node.notes) >= count + 3)
    assert watch.timeouts == seen
    watch.cancel()
    assert not watch.armed
