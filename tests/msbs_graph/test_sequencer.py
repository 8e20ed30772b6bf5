"""msbs_graph.sequencer: lockstep inputs through a Sequencer, without ROS (the inlet is a
stand-in that keeps each channel's callback)."""

from __future__ import annotations

from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

from msbs_graph.sequencer import sequence, sequence_fields


class Harness:
    """A fake inlet and the step, restart and republish hooks, recording what they get."""

    def __init__(self) -> None:
        self.callbacks: dict[str, Callable[[Any], None]] = {}
        self.steps: list[tuple[int, dict[str, Any]]] = []
        self.restarts: list[int] = []
        self.resent: list[bytes] = []

    def inlet(self, msg_type: type, topic: str, callback: Callable[[Any], None]) -> object:
        self.callbacks[topic] = callback
        return object()

    def step(self, k: int, inputs: dict[str, Any]) -> bytes:
        self.steps.append((k, inputs))
        return f"out {k}".encode()


def _msg(k: int, **fields: Any) -> Any:
    return SimpleNamespace(sample_index=k, **fields)


def test_a_step_is_computed_once_all_its_inputs_are_here_in_order() -> None:
    h = Harness()
    seq = sequence(
        h.inlet,
        {
            "position": (object, "/p", 0),
            "current": (object, "/i", 0),
            "estimate": (object, "/e", 1),
        },
        h.step,
        h.restarts.append,
        h.resent.append,
    )
    assert set(h.callbacks) == {"/p", "/i", "/e"}
    h.callbacks["/i"](_msg(0, current=1.0))
    assert h.steps == []  # position 0 is missing
    h.callbacks["/p"](_msg(0, position=0.01))
    # Step 0 needs no estimate (f_hat(-1) = 0).
    assert [k for k, _ in h.steps] == [0]
    assert h.steps[0][1]["estimate"] is None and h.steps[0][1]["current"].current == 1.0
    h.callbacks["/p"](_msg(1))
    h.callbacks["/i"](_msg(1))
    assert len(h.steps) == 1  # step 1 waits for the estimate of sample 0
    h.callbacks["/e"](_msg(0, disturbance_estimate=0.5))
    assert [k for k, _ in h.steps] == [0, 1]
    assert h.steps[1][1]["estimate"].disturbance_estimate == 0.5
    # A resent input of step 1: its cached output again, not computed twice.
    h.callbacks["/p"](_msg(1))
    assert h.resent == [b"out 1"] and len(h.steps) == 2
    fields = sequence_fields(seq)
    assert fields["resent_outputs"] == 1 and fields["joined_late"] == 0
    assert fields["joined_at_step"] == 0


def test_a_late_joiner_going_back_restarts_there() -> None:
    h = Harness()
    seq = sequence(
        h.inlet, {"state": (object, "/s", 0)}, h.step, h.restarts.append, h.resent.append
    )
    # PlantState names its index `step`.
    h.callbacks["/s"](SimpleNamespace(step=5))
    assert [k for k, _ in h.steps] == [5]
    assert sequence_fields(seq)["joined_late"] == 1
    assert sequence_fields(seq)["joined_at_step"] == 5
    h.callbacks["/s"](SimpleNamespace(step=3))  # the run's earlier step: go back to it
    assert h.restarts == [3] and [k for k, _ in h.steps] == [5, 3]
    assert sequence_fields(seq)["rejoin_resets"] == 1


def test_real_time_has_no_sequencing_fields() -> None:
    assert sequence_fields(None) == {}
