"""Lockstep sequencing, without ROS: which inputs of which step are here, what to compute
next, and what to send again.

The deterministic mode runs the graph's loop exactly as the offline simulator does
(msbs.loop.simulator): at step k the plant publishes its state x(k) and current I(k),
the CCD turns x(k) into y(k), the estimator computes f_hat(k) from y(k) and I(k), and the
controller computes u(k) from y(k), I(k) and f_hat(k-1); the plant advances on u(k).
Every node computes its steps strictly in order, each from exactly its inputs of that
step, whatever order the messages of different topics arrive in.

Messages can arrive late, twice, or not at all (a reader that matched late, a node that
restarted, a message dropped by an overloaded link). The protocol recovers with three
rules, shared by every node through `Sequencer`:

1. Inputs are kept by sample index until their step is computed (and `keep` steps
   longer), so any arrival order gives the same computation.
2. The plant, when the command of step k has not come within `lockstep_timeout`, sends
   steps k-1 and k again (`Stepper.resend_steps`). Command k depends on y(k), I(k) and
   f_hat(k-1), which depends on y(k-1) and I(k-1); every earlier step was already
   answered. So those two steps carry every dependency of the stuck step.
3. A node that receives an input of a step it has already computed sends its cached
   output of that step again (`REPUBLISH`): the resend flows down the loop, and a lost
   message on any link, at start-up or mid-run, is sent again by its writer.

A source that skips steps (a rig that fell silent for a while and resumes further on)
is seen as an input of a step at least `lead` steps past the next one: no lockstep plant
can get there without this node's output, so those steps will never come. The node
skips forward to that step (`skipped` counts the steps), and the first step after the
gap needs no input of a lagged channel (the controller's first command after a gap uses
no estimate, as at sample 0).

A node that (re)starts in the middle of a run joins at the first step whose inputs are
all there; if inputs of an earlier step arrive later (a resend, another topic's reader
matched later), it starts again from that step (`RESET`), since the step it is missing
may be the one the loop waits for. A node that has seen an input of sample 0 is at the
start of the run and starts at step 0, so a start-up loss never costs determinism. After
a restart a run completes but, as the node's state was lost, does not equal `msbs sim`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["COMPUTE", "REPUBLISH", "RESET", "Sequencer", "Stepper"]

COMPUTE = "compute"
REPUBLISH = "republish"
RESET = "reset"

# Inputs and outputs kept per node, in steps: a resend reaches back two steps; the rest
# is margin for messages delayed behind a few steps of traffic.
KEEP = 16
# Inputs further ahead of the next step than this cannot belong to a lockstep run (the
# plant is never more than one step ahead of a node's next step); kept out of memory.
MAX_AHEAD = 64

Action = tuple[str, int, dict[str, Any] | None]


class Sequencer:
    """Input bookkeeping of one lockstep node.

    `lags` names the node's input channels and, for each, how many steps later than its
    sample index an input is used: 0 for inputs of the same step, 1 for the controller's
    estimate (command k uses f_hat(k-1)). A step j needs, from each channel, the input
    of index j - lag; none where that index is negative (f_hat(-1) is 0). `lead`: how
    many steps past its next one a lockstep source can be while it waits for this node
    (the estimator 2: the controller needs f_hat(k-1) only at step k; the others 1); an
    input of a lag-0 channel that far ahead means the source skipped steps.

    `offer(channel, index, value)` returns the actions to take, in order:
    (COMPUTE, j, inputs) compute step j from `inputs` (channel -> value) and then call
    `store(j, output)`; (REPUBLISH, j, None) send `output(j)` again; (RESET, j, None)
    reset the node's state (a late joiner going back to step j, whose COMPUTE follows).
    """

    def __init__(self, lags: Mapping[str, int], lead: int = 1, keep: int = KEEP) -> None:
        if not lags or any(lag < 0 for lag in lags.values()):
            raise ValueError(f"lags must name at least one channel, none negative: {lags}")
        if lead < 1:
            raise ValueError(f"lead must be at least 1, got {lead}")
        self.lags = dict(lags)
        self.lead = lead
        self.keep = keep
        self.floor = 0  # inputs of lower indices are not needed (none before sample 0)
        self.inputs: dict[str, dict[int, Any]] = {c: {} for c in lags}
        # Per channel, the index below which every input has been pruned (_prune).
        self._low: dict[str, int] = {c: -(2**62) for c in lags}
        self.outputs: dict[int, Any] = {}
        self.next: int | None = None  # the next step to compute; None: not joined yet
        self.start = 0  # the first step computed since joining (or the last reset)
        self.joined_late = False
        self.counts = {
            "duplicates": 0,
            "republished": 0,
            "stale": 0,
            "ahead": 0,
            "joins_late": 0,
            "resets": 0,
            "skipped": 0,
        }

    # ---------------------------------------------------------------- inputs
    def offer(self, channel: str, index: int, value: Any) -> list[Action]:
        """Record input `index` of `channel`; what to do now (see the class)."""
        step = index + self.lags[channel]
        nxt = self.next
        buf = self.inputs[channel]
        if nxt is not None and step < nxt:
            if step in self.outputs:
                self.counts["republished"] += 1
                return [(REPUBLISH, step, None)]
            if self.joined_late and step < self.start:
                buf.setdefault(index, value)
                self._low[channel] = min(self._low[channel], index)  # pruned again later
                if self._complete(step):
                    return self._reset(step)
                return []
            self.counts["stale"] += 1
            return []
        if nxt is not None and step >= nxt + self.lead and self.lags[channel] == 0:
            if index not in buf:
                buf[index] = value
            return self._skip_to(step)
        if nxt is not None and step >= nxt + MAX_AHEAD:
            self.counts["ahead"] += 1
            return []
        if index in buf:
            self.counts["duplicates"] += 1
            return []
        buf[index] = value
        if nxt is None and not self._join(index):
            return []
        return self._run()

    def store(self, step: int, output: Any) -> None:
        """Keep the output computed for `step`, for a later REPUBLISH."""
        self.outputs[step] = output
        self.outputs.pop(step - self.keep, None)

    def output(self, step: int) -> Any:
        """The output stored for `step` (KeyError once it is older than `keep` steps)."""
        return self.outputs[step]

    # ---------------------------------------------------------------- internals
    def _complete(self, step: int) -> bool:
        for channel, lag in self.lags.items():
            index = step - lag
            if index >= self.floor and index not in self.inputs[channel]:
                return False
        return True

    def _skip_to(self, step: int) -> list[Action]:
        assert self.next is not None
        self.counts["skipped"] += step - self.next
        self.next = self.floor = step
        return self._run()

    def _join(self, index: int) -> bool:
        if index == 0:  # the start of the run: step 0, whatever else is missing
            self.next = self.start = 0
            return True
        steps = sorted({i + self.lags[c] for c, buf in self.inputs.items() for i in buf})
        for step in steps:
            if self._complete(step):
                self.next = self.start = step
                self.joined_late = True
                self.counts["joins_late"] += 1
                return True
        return False

    def _reset(self, step: int) -> list[Action]:
        self.counts["resets"] += 1
        self.outputs.clear()
        self.next = self.start = step
        return [(RESET, step, None), *self._run()]

    def _run(self) -> list[Action]:
        actions: list[Action] = []
        j = self.next
        assert j is not None
        while self._complete(j):
            actions.append(
                (
                    COMPUTE,
                    j,
                    {
                        c: buf.get(j - self.lags[c]) if j - self.lags[c] >= self.floor else None
                        for c, buf in self.inputs.items()
                    },
                )
            )
            j += 1
        if j != self.next:
            self.next = j
            self._prune(j)
        return actions

    def _prune(self, nxt: int) -> None:
        # A node that joined at the start never goes back, so inputs of steps before
        # nxt - keep are of no more use. A late joiner can still go back to a step after
        # start - keep (RESET, which recomputes from there), so it keeps those.
        # Incremental, from the lowest index not yet pruned: a scan of the whole buffer
        # every step made a run quadratic (a 12,000-step run: 204 us per step in the
        # controller's three channels, when nothing before step 0 - keep was pruned).
        base = min(nxt, self.start) if self.joined_late else nxt
        for channel, buf in self.inputs.items():
            oldest = base - self.keep - self.lags[channel]
            low = self._low[channel]
            if oldest <= low:
                continue
            if oldest - low > len(buf):  # a long skip: fewer entries than indices
                for index in [i for i in buf if i < oldest]:
                    del buf[index]
            else:
                for index in range(low, oldest):
                    buf.pop(index, None)
            self._low[channel] = oldest


class Stepper:
    """The plant's side: the step it waits on and what a resend sends again."""

    def __init__(self) -> None:
        self.k = 0
        self.resends = 0

    def answers(self, index: int) -> bool:
        """True when a command of sample `index` lets the plant advance (it answers the
        step the plant waits on); False for a duplicate or a late repeat."""
        return index == self.k

    def advance(self) -> int:
        """Move the plant to the next step; that step's index."""
        self.k += 1
        return self.k

    def resend_steps(self) -> tuple[int, ...]:
        """The steps a resend publishes again, oldest first: every dependency of the
        stuck step k (see the module docstring)."""
        self.resends += 1
        return (self.k - 1, self.k) if self.k > 0 else (0,)
