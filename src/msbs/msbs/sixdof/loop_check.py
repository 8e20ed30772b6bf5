"""The 6-DOF whole-loop check between the graph's estimator and controller nodes (pure;
issue 24 stage 3, docs/model-6dof.md Sections 12 and 16).

The one-axis graph's rule (msbs.loop.check.LoopGuard, docs/graph.md "The whole-loop
check"), for the 6-DOF loop: each of the two nodes publishes its values
(msbs_graph.loop_values, roles ESTIMATOR and CONTROLLER here, apart from the one-axis
graph's), and judges its own values with the other's last report through
msbs.sixdof.stability.SixDofClosedLoop.check (every axis held, the target reachable, the
linearised loop stable), the preset's defaults standing in for a peer that has not
reported yet (with this node's control period). At start-up a failure is a refusal; a
peer's report that makes the loop fail refuses the node that started last and has not been
confirmed by a complete check (it brought the values in), else the loop is UNSAFE (kept
running, reported). A change of one of LOOP_NAMES is refused when the loop with it fails.
`allow_unstable` (the controller's) keeps running with a warning.
"""

from __future__ import annotations

from collections.abc import Mapping

from msbs.estimation.estimators import EstimatorSettings
from msbs.estimation.params import ESTIMATOR_PARAMS
from msbs.loop.check import PENDING, StartupRule
from msbs.params import LOOP_PARAMS, ParamError, ParamTable, Value
from msbs.sixdof.controller import SIXDOF_CONTROLLER_TABLE, SixDofControllerSettings
from msbs.sixdof.stability import SixDofClosedLoop

__all__ = ["CONTROLLER", "ESTIMATOR", "LOOP_NAMES", "TABLES", "SixDofLoopGuard", "check_values"]

ESTIMATOR = "sixdof_estimator"
CONTROLLER = "sixdof_controller"
# The block of values each role reports (and the check reads); the controller's
# allow_unstable too, which the estimator's check then honours.
TABLES: dict[str, ParamTable] = {
    ESTIMATOR: ESTIMATOR_PARAMS,
    CONTROLLER: ParamTable.union(SIXDOF_CONTROLLER_TABLE, LOOP_PARAMS.subset(("allow_unstable",))),
}
LOOP_NAMES = frozenset(n for t in TABLES.values() for n in t.names())


def check_values(estimator: Mapping[str, Value], controller: Mapping[str, Value]) -> str | None:
    """None when the 6-DOF loop of these estimator and controller values holds every axis
    (SixDofClosedLoop.check, the controller's model as the plant), else the reason."""
    est_t, ctl_t = estimator["control_period"], controller["control_period"]
    if est_t != ctl_t:
        return (
            f"the loop nodes run at different control periods: {ESTIMATOR} {float(est_t):g} s, "
            f"{CONTROLLER} {float(ctl_t):g} s"
        )
    try:
        ctl = SixDofControllerSettings.from_values(controller)
        est = EstimatorSettings.from_values(estimator)
        return SixDofClosedLoop(ctl.model, est, ctl).check()
    except (ParamError, ValueError, ArithmeticError) as exc:
        return f"the 6-DOF stability check could not run: {exc}"


class SixDofLoopGuard(StartupRule):
    """The check as node `role` (ESTIMATOR or CONTROLLER) sees it, with msbs.loop.check.
    LoopGuard's interface and its start-up rule (msbs.loop.check.StartupRule): `start(own)`,
    `update(role, values, started_ns)`, `review(own)`, `check(own)`, `state`, `reason`."""

    names = LOOP_NAMES  # a change of these can change the loop (msbs_graph.loop_guard)

    def __init__(self, preset: str, role: str, started_ns: int) -> None:
        if role not in TABLES:
            raise ValueError(f"unknown 6-DOF loop role {role!r}; known: {', '.join(TABLES)}")
        self.preset = preset
        self.role = role
        self.peer = CONTROLLER if role == ESTIMATOR else ESTIMATOR
        self.started_ns = started_ns
        self.known: dict[str, Value] | None = None  # the peer's last report
        self.peer_started = 0
        self.confirmed = False
        self.state = PENDING
        self.reason: str | None = None

    def update(self, role: str, values: Mapping[str, Value], started_ns: int = 0) -> bool:
        """Take a report; True when it is the peer's and changed its values."""
        if role != self.peer:
            return False
        new = {n: values[n] for n in TABLES[role].names() if n in values}
        changed = new != self.known
        self.known = new
        self.peer_started = started_ns
        return changed

    def peers(self) -> list[str]:
        """The reported roles the check uses."""
        return [] if self.known is None else [self.peer]

    def complete(self, own: Mapping[str, Value]) -> bool:
        """The peer's values are known (else its preset defaults stand in)."""
        return self.known is not None

    def check(self, own: Mapping[str, Value]) -> str | None:
        """The reason the loop with this node's values `own` and the peer's fails, or None."""
        peer = {
            **TABLES[self.peer].defaults(self.preset),
            "control_period": own["control_period"],
            **(self.known or {}),
        }
        mine = {**TABLES[self.role].defaults(self.preset), **own}
        est, ctl = (mine, peer) if self.role == ESTIMATOR else (peer, mine)
        return check_values(est, ctl)

    def allowed(self, own: Mapping[str, Value]) -> bool:
        """allow_unstable is the controller's; the estimator reads the controller's report."""
        values = own if self.role == CONTROLLER else (self.known or {})
        return bool(values.get("allow_unstable", False))

    def started_last(self) -> bool:
        """Whether this node started after the peer (its report's start time)."""
        return self.started_ns >= self.peer_started
