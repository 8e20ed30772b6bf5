"""One stability check of the whole loop, with the values every loop node has (pure).

The plant, the estimator and the controller each hold their own parameters (the
estimator's and controller's model of the plant may differ from the plant itself), and
each publishes them (msbs_graph.loop_values). `LoopCheck` keeps the latest values of
each block, the preset's defaults standing in for a block that has not reported (the
rig's plant: no plant node publishes, and the preset describes the rig), and checks a
would-be set of one node's values against the others' with msbs.loop.stability.

What can be checked depends on what is known:
- the controller's values decide the loop (gains, target, compensation): until they are
  known, nothing is checked (`complete` is False) and nothing is refused;
- with compensation on, the estimator's values enter the loop; until they are known the
  controller uses no estimate at all (it gates the compensation on `complete`), so the
  loop that runs, and is checked, is the controller's with compensation `none`.
"""

from __future__ import annotations

from collections.abc import Mapping

from msbs.loop.stability import check_loop
from msbs.params import Value
from msbs.settings import NODE_TABLES

PLANT = "plant"
ESTIMATOR = "disturbance_estimator"
CONTROLLER = "controller"
# The loop's nodes and the block of values each reports: msbs.settings, the one definition.
TABLES = NODE_TABLES
# A change of these names can change the loop's dynamics (run-time parameters of the
# graph, the stale timeout, the disturbance profile cannot).
LOOP_NAMES = frozenset(n for t in TABLES.values() for n in t.names())


class LoopCheck:
    """The loop's values as seen from node `role` (one of TABLES)."""

    def __init__(self, preset: str, role: str) -> None:
        if role not in TABLES:
            raise ValueError(f"unknown loop role {role!r}; known: {', '.join(TABLES)}")
        self.preset = preset
        self.role = role
        self.known: dict[str, dict[str, Value]] = {}
        self.started: dict[str, int] = {}  # when each peer started (ns, its report)

    def update(self, role: str, values: Mapping[str, Value], started_ns: int = 0) -> bool:
        """Take a peer's report; True when it changed anything (a re-check is due)."""
        if role not in TABLES or role == self.role:
            return False
        new = {n: values[n] for n in TABLES[role].names() if n in values}
        changed = self.known.get(role) != new
        self.known[role] = new
        self.started[role] = started_ns
        return changed

    def _block(self, role: str, own: Mapping[str, Value]) -> dict[str, Value]:
        if role == self.role:
            return {**TABLES[role].defaults(self.preset), **own}
        # One sampled loop has one period: a block that has not reported runs at ours.
        return {
            **TABLES[role].defaults(self.preset),
            "control_period": own["control_period"],
            **self.known.get(role, {}),
        }

    def complete(self, own: Mapping[str, Value]) -> bool:
        """Every value that decides the loop is known (own, or reported)."""
        if self.role != CONTROLLER and CONTROLLER not in self.known:
            return False
        ctl = self._block(CONTROLLER, own)
        return ctl["compensation"] == "none" or self.role == ESTIMATOR or ESTIMATOR in self.known

    def peers(self) -> list[str]:
        """The reported blocks whose values the check uses."""
        return sorted(self.known)

    def check(self, own: Mapping[str, Value]) -> str | None:
        """None when the loop with this node's values `own` and the others' is stable (or
        cannot be judged yet: the controller's values unknown), else the reason."""
        if self.role != CONTROLLER and CONTROLLER not in self.known:
            return None
        periods = {r: self._block(r, own)["control_period"] for r in (self.role, *self.known)}
        if len(set(periods.values())) > 1:
            return "the loop nodes run at different control periods: " + ", ".join(
                f"{r} {float(t):g} s" for r, t in sorted(periods.items())
            )
        ctl = self._block(CONTROLLER, own)
        if not self.complete(own):
            ctl["compensation"] = "none"  # no estimate is used until the estimator reports
        try:
            return check_loop(self._block(PLANT, own), self._block(ESTIMATOR, own), ctl)
        except (ValueError, ArithmeticError) as exc:
            return f"the stability check could not run: {exc}"


OK = "ok"
PENDING = "pending"
REFUSE = "refuse"
UNSAFE = "unsafe"


class StartupRule:
    """The start-up rule every loop guard keeps (docs/graph.md), over its `check`.

    At construction a node checks what it can (`start`): a reason there is a refusal
    (exit 2). Its start-up is confirmed by the first complete check that passes. When a
    peer's report completes a check that fails, the node refuses to run (REFUSE) if it is
    not confirmed yet and started last of the nodes checked (the newcomer brought the
    values in); otherwise the loop is UNSAFE: the node keeps running and reports it (the
    controller then uses no estimate). `allow_unstable` keeps a failing loop running,
    warned. A guard gives `check`, `complete`, `peers` and `started_last`."""

    started_ns: int
    confirmed: bool
    state: str
    reason: str | None

    def check(self, own: Mapping[str, Value]) -> str | None:
        """The reason the loop with this node's values fails, or None."""
        raise NotImplementedError

    def complete(self, own: Mapping[str, Value]) -> bool:
        """Whether every peer's values are known."""
        raise NotImplementedError

    def peers(self) -> list[str]:
        """The reported roles the check uses."""
        raise NotImplementedError

    def started_last(self) -> bool:
        """Whether this node started after every peer the check uses."""
        raise NotImplementedError

    def allowed(self, own: Mapping[str, Value]) -> bool:
        """Whether `allow_unstable` keeps a failing loop running."""
        return bool(own.get("allow_unstable", False))

    def start(self, own: Mapping[str, Value]) -> str | None:
        """The start-up check with what is known so far; a reason means: refuse."""
        reason = self.check(own)
        if reason is not None and self.allowed(own):
            self.confirmed, self.state, self.reason = True, OK, reason  # kept, and warned
            return None
        if reason is None and self.complete(own):
            self.confirmed, self.state = True, OK
        return reason

    def review(self, own: Mapping[str, Value]) -> str:
        """After a report or an own change: OK, PENDING, REFUSE or UNSAFE (`reason`)."""
        if not self.complete(own):
            self.state, self.reason = PENDING, None
            return PENDING
        reason = self.check(own)
        self.reason = reason
        if reason is None or self.allowed(own):
            self.confirmed, self.state = True, OK
            return OK
        self.reason = f"with the values of {', '.join(self.peers())}: {reason}"
        self.state = REFUSE if not self.confirmed and self.started_last() else UNSAFE
        return self.state


class LoopGuard(LoopCheck, StartupRule):
    """LoopCheck plus the start-up rule the loop nodes share (StartupRule)."""

    def __init__(self, preset: str, role: str, started_ns: int) -> None:
        super().__init__(preset, role)
        self.started_ns = started_ns
        self.confirmed = False
        self.state = PENDING
        self.reason: str | None = None

    def started_last(self) -> bool:
        """Whether this node started after every node whose report the check used."""
        return all(self.started_ns >= t for t in self.started.values())
