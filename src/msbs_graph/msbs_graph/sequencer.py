"""Lockstep inputs: a node's inputs through one msbs.loop.lockstep.Sequencer.

In lockstep every input of a loop node is executed, and the Sequencer decides what each
message means: step k is computed once all its inputs (each at its lag) are here,
strictly in order, whatever order they arrive in; a repeated input (the plant resending
a step) sends the cached output of its step again, never computing it twice; a late
joiner going back restarts the node's state there. That is what makes a lockstep run
deterministic and equal to `msbs sim` (msbs.loop.lockstep has the protocol).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from typing import Any

from msbs.loop import lockstep

__all__ = ["REAL_TIME_PLANT_LEAD", "StepHandler", "sequence", "sequence_fields"]

# The lead (msbs.loop.lockstep.Sequencer) of a sequenced node whose plant may run in real
# time (the 6-DOF graph's, docs/model-6dof.md Section 17): the plant's tick does not wait
# for the node, so inputs of later steps arrive while a slower input of this step is still
# on its way (C1's pose is a hop behind the plant's currents), and a lead of 1 or 2 skipped
# nearly every step (a real-time run: 1138 of 4000 commands sent). A source this far ahead
# (20 ms at 2 kHz, within MAX_AHEAD) has skipped steps: the node goes on from there. In
# lockstep no source is more than 2 steps ahead: the same steps are computed.
REAL_TIME_PLANT_LEAD = 40

# A lockstep step's handler: (k, the inputs of step k by channel) -> the output it sent,
# packed (the Sequencer caches it for a resend).
StepHandler = Callable[[int, dict[str, Any]], bytes]


def sequence(
    inlet: Callable[[type, str, Callable[[Any], None]], object],
    inputs: Mapping[str, tuple[type, str, int]],
    step: StepHandler,
    restart: Callable[[int], None],
    republish: Callable[[bytes], None],
    lead: int = 1,
) -> lockstep.Sequencer:
    """Subscribe to `inputs` (channel -> (message type, topic, lag)) with `inlet(type,
    topic, callback)` and run them through a Sequencer: each step k goes to `step(k,
    inputs)` once all its inputs are here, in order (it publishes the step's output and
    returns it packed); a repeated input passes the cached output of its step to
    `republish`; a late joiner going back calls `restart(k)`. `lead`: how many steps
    past its next one a source can be while it waits for this node (Sequencer)."""
    seq = lockstep.Sequencer({c: lag for c, (_t, _topic, lag) in inputs.items()}, lead=lead)

    def run(channel: str, msg: Any) -> None:
        # PlantState names its index `step`; every other loop message `sample_index`.
        index = msg.step if channel == "state" else msg.sample_index
        for kind, k, got in seq.offer(channel, index, msg):
            if kind == lockstep.COMPUTE:
                # A COMPUTE always carries its step's inputs (Action types them optional).
                assert got is not None
                seq.store(k, step(k, got))
            elif kind == lockstep.REPUBLISH:
                republish(seq.output(k))
            else:
                restart(k)

    for channel, (msg_type, topic, _lag) in inputs.items():
        inlet(msg_type, topic, functools.partial(run, channel))
    return seq


def sequence_fields(seq: lockstep.Sequencer | None) -> dict[str, object]:
    """A lockstep node's sequencing counts for its diagnostics (none in real time).

    `joined_late` > 0 says the node started in the middle of a run (it was restarted):
    the runner reports it, and the run no longer equals `msbs sim`."""
    if seq is None:
        return {}
    c = seq.counts
    return {
        "resent_outputs": c["republished"],
        "duplicate_inputs": c["duplicates"],
        "stale_inputs": c["stale"],
        "dropped_ahead": c["ahead"],
        "joined_late": c["joins_late"],
        "rejoin_resets": c["resets"],
        "joined_at_step": seq.start if seq.joined_late else 0,
    }
