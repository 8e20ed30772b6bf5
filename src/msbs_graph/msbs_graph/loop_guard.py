"""The whole-loop check's wiring, shared by the estimator and controller nodes.

Each of those nodes judges its parameters with the values the other loop nodes actually
have (msbs.loop.check.LoopGuard, the start-up rule of docs/graph.md):

- at start-up it publishes its values on the latched loop-values topic
  (msbs_graph.loop_values) and checks what it can: a failure ends the node (ParamError,
  exit 2), unless `allow_unstable` keeps it running with a warning;
- every peer's report re-checks the whole loop: a failure is a refusal (the node that
  started last brought the values in: exit 2, LoopNode.refuse) or an unsafe loop (kept
  running, noted at ERROR, reported in /diagnostics);
- a parameter change of a loop parameter is refused if the loop with it fails; an
  accepted one is published and re-reviewed.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from msbs.loop import check as loop_check
from msbs.params import ParamError, Value
from msbs_graph.loop_values import LoopValues
from msbs_graph.notes import ERROR

__all__ = ["WholeLoopGuard"]


class WholeLoopGuard:
    """The whole-loop check of `node` (a LoopNode) in loop role `role` (loop_check.
    ESTIMATOR or CONTROLLER); `unsafe` is appended to the note of an unsafe loop (what the
    node then does about it). Raises ParamError if the start-up values are refused.

    `make_guard(preset, role, started_ns)` builds another loop's guard with LoopGuard's
    interface and its `names` (the 6-DOF loop's: msbs.sixdof.loop_check.SixDofLoopGuard)."""

    def __init__(
        self,
        node: Any,
        role: str,
        unsafe: str = "",
        make_guard: Callable[[str, str, int], Any] | None = None,
    ) -> None:
        self.node = node
        self.unsafe = unsafe
        self.values = LoopValues(node, role, self._on_report)
        make = make_guard or loop_check.LoopGuard
        self.guard = make(node.params.preset, role, self.values.started_ns)
        # The names whose change can change the loop (the one-axis loop's by default).
        self.names: frozenset[str] = getattr(self.guard, "names", loop_check.LOOP_NAMES)
        reason = self.guard.start(node.values)
        if reason:
            raise ParamError(f"start-up parameters refused: {reason}")
        if self.guard.reason:
            node.get_logger().warning(f"allow_unstable: running although {self.guard.reason}")
        self.values.publish(node.values)

    @property
    def passed(self) -> bool:
        """The whole-loop check has passed with every peer's values."""
        return self.guard.state == loop_check.OK

    def check(self, new: Mapping[str, Value], changed: set[str]) -> str | None:
        """Why the would-be values `new` (with `changed` names) fail the whole loop with the
        peers' last reported values; None if they pass or no loop parameter changed."""
        if not changed & self.names:
            return None
        return self.guard.check(new)

    def applied(self, values: Mapping[str, Value]) -> None:
        """An accepted change: publish the node's values and review the loop with them."""
        self.values.publish(values)
        self.guard.review(values)

    def fields(self) -> dict[str, object]:
        """The diagnostics field of the check's state."""
        return {"loop_check": self.guard.state}

    def failure(self) -> str | None:
        """The diagnostics message while the loop fails its check, else None."""
        if self.guard.state == loop_check.UNSAFE:
            return f"whole-loop check fails {self.guard.reason}"
        return None

    def _on_report(self, role: str, values: dict[str, Value], started_ns: int) -> None:
        """A peer's values: re-check the whole loop (docs/graph.md, start-up rule)."""
        guard, node = self.guard, self.node
        if not guard.update(role, values, started_ns):
            return
        state = guard.review(node.values)
        if state == loop_check.REFUSE:
            node.refuse(f"start-up parameters: {guard.reason}")
        elif state == loop_check.UNSAFE:
            text = f"the whole loop fails its check {guard.reason}"
            node.note(
                "loop", guard.reason, text + (f"; {self.unsafe}" if self.unsafe else ""), ERROR
            )
        else:
            node.note(
                "loop", state, f"whole-loop check: {state} (values of {', '.join(guard.peers())})"
            )
