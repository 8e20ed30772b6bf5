"""The lockstep plant's progress watch (docs/graph.md, "The lockstep protocol"), one part
for plant_sim and the 6-DOF plant.

In lockstep the plant steps only when the command of the current step arrives. If none
arrives within `lockstep_timeout` seconds of wall time (a lost message, a stalled node),
the plant reports it (WARN, counted) and resends the steps its Stepper names, so the
nodes that missed them can answer; nothing is applied meanwhile.
"""

from __future__ import annotations

from collections.abc import Callable

from rclpy.timer import Timer

from msbs.loop.lockstep import Stepper
from msbs_graph.loop_node import WARN, LoopNode

__all__ = ["LockstepWatch"]


class LockstepWatch:
    """Every `lockstep_timeout` s, on `node`'s steady clock: progress if `progress()` (the
    node's count of steps taken) moved or `waiting()` (the node is busy on its own, e.g.
    holding a command back), else a timeout: counted in `timeouts`, noted, and
    `resend(j)` for every step `stepper.resend_steps()` names. `step()` is the step the
    plant waits on (for the notes)."""

    def __init__(
        self,
        node: LoopNode,
        stepper: Stepper,
        step: Callable[[], int],
        progress: Callable[[], int],
        resend: Callable[[int], None],
        waiting: Callable[[], bool] = lambda: False,
    ) -> None:
        self.node = node
        self.stepper = stepper
        self.step = step
        self.progress = progress
        self.resend = resend
        self.waiting = waiting
        self.timeouts = 0
        self._progress_at = 0
        self._timer: Timer | None = None

    def arm(self) -> None:
        """(Re)start the watch with the node's current `lockstep_timeout`."""
        if self._timer is not None:
            self.node.destroy_timer(self._timer)
        self._timer = self.node.create_timer(
            float(self.node.values["lockstep_timeout"]), self._check, clock=self.node.steady
        )

    @property
    def armed(self) -> bool:
        """Whether the watch runs (and so is re-armed on a new timeout)."""
        return self._timer is not None

    def cancel(self) -> None:
        """Stop watching (the run is complete)."""
        if self._timer is not None:
            self.node.destroy_timer(self._timer)
            self._timer = None

    def _check(self) -> None:
        k = self.step()
        done = self.progress()
        if done != self._progress_at or self.waiting():
            self._progress_at = done
            self.node.note("lockstep_wait", None, f"lockstep: running again at step {k}")
            return
        self.timeouts += 1
        steps = self.stepper.resend_steps()
        self.node.note(
            "lockstep_wait",
            k,
            f"lockstep: no command for step {k} within "
            f"{self.node.values['lockstep_timeout']} s; resending steps "
            f"{', '.join(map(str, steps))}",
            WARN,
        )
        for j in steps:
            self.resend(j)
