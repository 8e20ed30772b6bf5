"""Call a std_srvs/Trigger service (an e-stop, a re-arm) from a test's node: the one helper
of the in-process tests and the graph tests' probes.

`call_trigger(node, spin, service)` waits for the service, sends one request and returns
the answer; `spin(predicate, timeout)` spins the test's executor until the predicate holds
(the spin_until fixture's signature): `spun(executor)`, or `polled` for a node whose
executor a thread spins.

If the service never becomes ready, the failure says what the graph holds for it.
rclpy's `service_is_ready` (rmw_fastrtps) is true only when the graph lists as many
request readers as reply writers under the service's name and this client matched as
many of each: one half-listed server anywhere in the domain (a process stopped or killed
in its teardown) keeps a live one "not ready". A CI run waited 30 s in vain for a
bridge's /plant/estop in its own process, and what its graph held was not recorded.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # imported where called: conftest takes `spun` before any ROS import
    from std_srvs.srv import Trigger

__all__ = ["call_trigger", "polled", "servers_of", "spun"]

Spin = Callable[[Callable[[], bool], float], bool]


def polled(predicate: Callable[[], bool], timeout: float) -> bool:
    """Whether `predicate` holds within `timeout` s, polled every 20 ms (a `spin` for a
    node whose executor a thread spins)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def spun(executor: Any) -> Callable[..., bool]:
    """A `spin(predicate, timeout_sec=10.0)` that spins `executor` (20 ms at a time) until
    the predicate holds; whether it did (the spin_until fixtures)."""

    def spin(predicate: Callable[[], bool], timeout_sec: float = 10.0) -> bool:
        if timeout_sec <= 0:
            raise ValueError(f"timeout_sec must be positive, got {timeout_sec}")
        deadline = time.monotonic() + timeout_sec
        while not predicate():
            if time.monotonic() >= deadline:
                return False
            executor.spin_once(timeout_sec=0.02)
        return True

    return spin


def servers_of(node: Any, service: str) -> str:
    """What the graph lists under `service`: its request readers and reply writers, each
    by node (`_NODE_NAME_UNKNOWN_` for an endpoint whose node the graph lost)."""

    def who(infos: list[Any]) -> str:
        return ", ".join(f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos) or "none"

    from msbs_graph.readiness import service_servers

    readers, writers = service_servers(node, service)
    return (
        f"{len(readers)} request reader(s) ({who(readers)}), "
        f"{len(writers)} reply writer(s) ({who(writers)})"
    )


def call_trigger(
    node: Any,
    spin: Spin,
    service: str,
    before: Callable[[], None] | None = None,
    wait: float = 30.0,
    answer: float = 5.0,
) -> Trigger.Response:
    """Call Trigger `service` from `node` once it is ready (within `wait` s), right after
    `before()` if given (a re-arm needs the controller's last command within 0.5 s, and
    discovery of a service can take longer); its answer within `answer` s."""
    from std_srvs.srv import Trigger

    client = node.create_client(Trigger, service)
    if not spin(client.service_is_ready, wait):
        raise AssertionError(
            f"{service} not ready within {wait:g} s; the graph lists {servers_of(node, service)}"
        )
    if before is not None:
        before()
    future = client.call_async(Trigger.Request())
    assert spin(future.done, answer), f"{service} did not answer within {answer:g} s"
    result: Trigger.Response = future.result()
    return result
