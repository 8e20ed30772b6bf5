"""Drive a managed (lifecycle) node through its services, as `ros2 lifecycle set` does,
without ros2cli: what `msbs run --rig` does with the hardware bridge (docs/bridge.md,
"Lifecycle"). The node's `~/get_state` says where it is; `~/change_state` takes it
through configure, then activate (a transition it is past already is skipped, so a
bridge started with `autostart:=true` passes). A refused transition is returned with
the reason the node gives: ChangeState answers only success or not, so the reason is
read from its /diagnostics (`last_transition_error`, which the hardware bridge
publishes at once when a transition fails).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, NamedTuple

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.node import Node

__all__ = [
    "CALL_TIMEOUT_S",
    "GET_ATTEMPT_S",
    "REASON_WAIT_S",
    "SERVICE_TIMEOUT_S",
    "Refused",
    "bring_up",
]

# For the node's lifecycle services to appear: its process starting on a loaded machine.
SERVICE_TIMEOUT_S = 60.0
# For one transition's answer: a configure waits for the rig's handshake (the bridge's
# handshake_timeout, 5 s by default) before it answers.
CALL_TIMEOUT_S = 60.0
# One get_state attempt [s]. A request sent as soon as the service shows ready can lose
# its answer (the client's reader of the answers not matched yet: DDS discovery), so
# get_state, which changes nothing, is asked again until it answers; once it has, the
# node's services are matched both ways and change_state is sent once.
GET_ATTEMPT_S = 2.0
# After a refused transition, for the node's /diagnostics to bring its reason (the bridge
# reports at once, and once a second anyway).
REASON_WAIT_S = 3.0
# What each transition of the walk starts from (the ids are lifecycle_msgs' Transition).
WALK = (
    ("configure", Transition.TRANSITION_CONFIGURE, "unconfigured"),
    ("activate", Transition.TRANSITION_ACTIVATE, "inactive"),
)


class Refused(NamedTuple):
    """A transition the node refused (or did not answer), and why."""

    transition: str
    reason: str


def bring_up(
    node: Node,
    target: str,
    spin: Callable[[float], None],
    give_up: Callable[[], bool],
    reason: Callable[[], str],
) -> Refused | None:
    """Take the managed node `target` (its fully qualified name, e.g. /plant) to ACTIVE
    through the services, using `node`'s clients, spinning with `spin(seconds)`.

    None when it is active, or when `give_up()` turned true meanwhile (the run was
    interrupted, or the node's process exited: the caller sees that itself); else the
    refused transition and its reason (`reason()` is the node's own, as its diagnostics
    carry it; '' while none has arrived)."""
    get = node.create_client(GetState, f"{target}/get_state")
    change = node.create_client(ChangeState, f"{target}/change_state")
    try:
        deadline = time.monotonic() + SERVICE_TIMEOUT_S
        while not (get.service_is_ready() and change.service_is_ready()):
            if give_up():
                return None
            if time.monotonic() > deadline:
                return Refused(
                    "configure",
                    f"{target}/change_state did not appear within {SERVICE_TIMEOUT_S:g} s",
                )
            spin(0.05)
        state = _state(get, spin, give_up, deadline)
        if state is None:
            if give_up():
                return None
            return Refused(
                "configure", f"{target}/get_state: no answer within {SERVICE_TIMEOUT_S:g} s"
            )
        walked = _walk(get, change, state, spin, give_up, reason)
        if not isinstance(walked, str):
            return walked  # refused, or None once give_up()
        if walked != "active":
            return Refused("activate", f"{target} is {walked}, not active")
        return None
    finally:
        node.destroy_client(get)
        node.destroy_client(change)


def _walk(
    get: Any,
    change: Any,
    state: str,
    spin: Callable[[float], None],
    give_up: Callable[[], bool],
    reason: Callable[[], str],
) -> str | Refused | None:
    """Each transition of WALK from `state` on (configure, activate): the state reached,
    the refused transition and why, or None once `give_up()`."""
    for name, transition_id, start in WALK:
        if state != start:
            continue  # past it already (autostart), or refused below
        answer = _call(
            change,
            ChangeState.Request(transition=Transition(id=transition_id)),
            spin,
            give_up,
        )
        if answer is None:
            if give_up():
                return None
            # The answer may be what was lost: where did the transition end?
            now = _state(get, spin, give_up, time.monotonic() + 3 * GET_ATTEMPT_S)
            goal = "inactive" if name == "configure" else "active"
            if now != goal:
                return Refused(name, f"no answer within {CALL_TIMEOUT_S:g} s (now {now})")
            state = goal
            continue
        if not answer.success:
            return Refused(name, _reason(reason, spin) or f"{name} failed (see its log)")
        state = "inactive" if name == "configure" else "active"
    return state


def _state(
    get: Any, spin: Callable[[float], None], give_up: Callable[[], bool], deadline: float
) -> str | None:
    """The node's state label from get_state, asked every GET_ATTEMPT_S until it answers
    (None past `deadline` or once `give_up()`)."""
    while time.monotonic() < deadline and not give_up():
        got = _call(get, GetState.Request(), spin, give_up, GET_ATTEMPT_S)
        if got is not None:
            return str(got.current_state.label)
    return None


def _call(
    client: Any,
    request: Any,
    spin: Callable[[float], None],
    give_up: Callable[[], bool],
    timeout: float = CALL_TIMEOUT_S,
) -> Any:
    """The answer to `request`, or None after `timeout` [s] or once `give_up()`."""
    future = client.call_async(request)
    deadline = time.monotonic() + timeout
    while not future.done():
        if give_up() or time.monotonic() > deadline:
            future.cancel()
            return None
        spin(0.02)
    return future.result()


def _reason(reason: Callable[[], str], spin: Callable[[float], None]) -> str:
    """The node's reason for its refusal, waiting up to REASON_WAIT_S for it."""
    deadline = time.monotonic() + REASON_WAIT_S
    while True:
        text = reason()
        if text and text != "none":
            return text
        if time.monotonic() > deadline:
            return ""
        spin(0.05)
