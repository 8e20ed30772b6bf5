"""msbs estop | rearm | status | param: an operator's commands for a running msbs graph.

What `ros2 service call`, `ros2 topic echo /diagnostics` and `ros2 param` would do, for a
machine without ros2cli (the PyPI wheels have none). Each command joins the graph on the
user's DDS domain (ROS_DOMAIN_ID, as `msbs run` prints it, or `--domain N`):

- `msbs estop`: latch the plant side's e-stop (/plant/estop: 0 V on the coil until a
  re-arm; msbs.runtime.coil_guard);
- `msbs rearm`: ask the plant to re-arm (/plant/rearm); refused, with the plant's reason,
  while the bound controller is not answering or reports a bad input (exit 1);
- `msbs status`: one line per node: its diagnostics level and message (the latest report
  of each node, kept by /diagnostics' TRANSIENT_LOCAL history), then the plant's latch
  (the one-axis graph's /msbs/safety, the 6-DOF graph's /msbs/sixdof/safety);
- `msbs param get NODE NAME` / `msbs param set NODE NAME VALUE`: a node's parameter
  through its parameter services. The value is checked against the parameter's spec
  first (type, range, did-you-mean: the same refusal as `--set`), and the node's own
  answer is printed (a refused change gives its reason and exit 1).

A service's answer can be lost (Fast DDS, while discovery is incomplete: `_Session.call`):
an e-stop and a parameter read are sent again until answered, and sent even when the graph
never calls the service ready (a half-listed server of the same name); a re-arm or a
parameter set is sent once, when ready (a late copy could clear a newer latch, or undo a
newer change), and an unanswered e-stop or re-arm is judged by the plant's latch published
after the request.

Exit codes: 0 done, 1 refused by the node or nothing answered, 2 bad arguments.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from typing import Any

from msbs.params import ParamError, ParamTable, Value, did_you_mean

WAIT_S = 10.0  # how long to wait for a service or for the nodes' reports [s]
# A request unanswered this long is sent again [s]: its answer may have been dropped
# (_Session.call). Far above a served request's round trip (milliseconds, loaded or not).
RESEND_S = 1.0
# After a request with no answer: how long to read the plant's latch for messages that
# came after the request [s] (the latch is published at each change and every 1 s: two).
LATCH_WAIT_S = 3.0

__all__ = ["ESTOP", "PARAM", "REARM", "STATUS", "Command", "parse_value", "run"]


class Command:
    """One operator command as msbs_bringup.cli takes it: HELP, __doc__, add_arguments, run."""

    def __init__(self, action: str, help_text: str, doc: str) -> None:
        self.action = action
        self.HELP = help_text
        self.__doc__ = doc

    def add_arguments(self, p: argparse.ArgumentParser) -> None:
        """The command's options."""
        add_arguments(p, self.action)

    def run(self, args: argparse.Namespace) -> int:
        """Run it; the exit code."""
        args.action = self.action
        return run(args)


def add_arguments(p: argparse.ArgumentParser, action: str) -> None:
    """The options of the operator command `action`."""
    if action == "param":
        p.add_argument("verb", choices=("get", "set"), help="read or change a parameter")
        p.add_argument("node", help="the node's name (plant, controller, ...)")
        p.add_argument("name", help="the parameter's name")
        p.add_argument("value", nargs="?", help="set: the new value")
    p.add_argument(
        "--domain",
        type=int,
        help="the graph's DDS domain (default: ROS_DOMAIN_ID; `msbs run` prints its own)",
    )
    p.add_argument(
        "--wait", type=float, default=WAIT_S, help="seconds to wait for the graph to answer"
    )


def _table(node: str, name: str) -> ParamTable:
    """The parameter table of msbs node `node`, ParamError (with did-you-mean) unless it
    is one and has a parameter `name`."""
    from msbs_bringup.node_registry import node_tables

    tables = node_tables()
    if node not in tables:
        raise ParamError(
            f"no msbs node {node!r}{did_you_mean(node, tables)}: one of {', '.join(tables)}"
        )
    table = tables[node]
    if name not in table:
        raise ParamError(f"{node} has no parameter {name!r}{did_you_mean(name, table.names())}")
    return table


def parse_value(node: str, name: str, text: str) -> Value:
    """`text` as the value of parameter `name` of `node`, checked against its spec (the
    refusal `--set` gives: unknown name with did-you-mean, wrong type, out of range)."""
    return _table(node, name)[name].check(_literal(text))


def _literal(text: str) -> object:
    """A command-line word as a bool, int, float or string."""
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


class _Session:
    """One rclpy context and node on the graph's domain, for one command."""

    def __init__(self, domain: int | None) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        from msbs_graph import middleware

        if domain is None:
            domain = int(os.environ.get("ROS_DOMAIN_ID", "0"))
        middleware.use_profile()
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.domain = domain
        self.node = Node("msbs_operator", context=self.context, start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.sent = 0  # requests sent by the last call (more than one: resent)
        self.sent_at = 0.0  # steady clock of the last call's first request
        self.found = False  # whether the last call's service was discovered at all
        self.halves = (0, 0)  # its request readers and reply writers, when last counted

    def spin_until(self, done: Callable[[], bool], timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not done():
            left = end - time.monotonic()
            if left <= 0:
                return False
            self.executor.spin_once(timeout_sec=min(left, 0.05))
        return True

    def call(
        self, srv_type: type, name: str, request: Any, timeout: float, resend: bool = False
    ) -> Any:
        """The service's response, or None if it did not answer within `timeout`
        (`found`: whether the service was ready or listed; `sent`: the requests sent).

        Fast DDS drops a service's answer when, 100 ms after it took the request, it has
        not yet matched this client's reply reader (discovery is asymmetric, and slow
        under load: rmw_fastrtps issue 842, open for Jazzy), so a request can be served
        and its answer lost. With `resend`, a request unanswered for RESEND_S is sent
        again until the timeout, and the first answer to any of them is taken: only for
        requests that are safe to repeat however late a copy lands (an e-stop: at worst
        it latches again; a parameter read). Never a re-arm or a parameter set: a late
        copy would clear a latch set since, or undo a change made since.

        A request that is safe to repeat is also sent whether or not the service is
        ready. rmw_fastrtps calls a service ready only when the graph lists as many
        request readers as reply writers under its name, and this client matched as many
        of each: one half-listed server anywhere in the domain (a process killed in its
        teardown stays listed until its 20 s lease ends; a server of other QoS) keeps a
        live plant "not ready". The request still reaches every reader it matched. A
        re-arm or a parameter set waits for ready, as it must not be sent twice."""
        client = self.node.create_client(srv_type, name)
        end = time.monotonic() + timeout
        self.sent, self.found = 0, False
        futures: list[Any] = []

        def answered() -> bool:
            return any(f.done() for f in futures)

        def send() -> None:
            if not self.sent:
                self.sent_at = time.monotonic()
            futures.append(client.call_async(request))
            self.sent += 1

        if not resend:
            if not self.spin_until(client.service_is_ready, timeout):
                self.found = self._listed(name)
                return None
            self.found = True
            send()
        else:
            # Not ready after RESEND_S: sent anyway (the service may never be "ready").
            last = time.monotonic()
            while not answered() and time.monotonic() < end:
                now = time.monotonic()
                if not self.found and client.service_is_ready():
                    self.found = True  # ready now: sent at once, not at the next resend
                    send()
                    last = now
                elif now - last >= RESEND_S:
                    send()
                    last = now
                self.spin_until(answered, min(0.05, max(end - now, 0.001)))
            self.found = self.found or self._listed(name)
        self.spin_until(answered, max(end - time.monotonic(), 0.5))
        done = [f for f in futures if f.done()]
        return done[0].result() if done else None

    def _listed(self, name: str) -> bool:
        """Whether the graph lists a server of `name` at all (ready or not); its request
        readers and reply writers counted in `halves`."""
        from msbs_graph.readiness import service_servers

        readers, writers = service_servers(self.node, name)
        self.halves = (len(readers), len(writers))
        return any(self.halves)

    def unanswered(self, what: str, wait: float) -> str:
        """Why the last call got no answer, in words, for `what` (a service or a node)."""
        if not self.found:
            sent = f" ({self.sent} requests sent)" if self.sent else ""
            return (
                f"{what} was not found within {wait:g} s on DDS domain {self.domain}{sent}: "
                "is a graph running there (msbs run prints its domain)?"
            )
        if not self.sent:
            readers, writers = self.halves
            return (
                f"{what} is listed on DDS domain {self.domain} but was not ready within "
                f"{wait:g} s, so nothing was sent: the graph lists {readers} request "
                f"reader(s) and {writers} reply writer(s) for it, and it is ready only when "
                "every one is matched and they are as many (a process killed in its "
                "teardown stays listed until its 20 s lease ends); try again"
            )
        said = f"{what} did not answer within {wait:g} s on DDS domain {self.domain}"
        if self.sent > 1:
            return f"{said} ({self.sent} requests sent)"
        return (
            f"{said}; it may have been served with its answer lost (Fast DDS, under load): "
            "msbs status shows the latch and msbs param get the value"
        )

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def run(args: argparse.Namespace) -> int:
    """Run one operator command (`args.action`); its exit code."""
    value: Value | None = None
    words: list[str] = []
    if args.action == "param":
        words = [args.verb, args.node, args.name]
        if (args.verb == "set") != (args.value is not None):
            print("msbs param: usage: get NODE NAME | set NODE NAME VALUE", file=sys.stderr)
            return 2
        if args.verb == "set":
            value = parse_value(args.node, args.name, args.value)
        else:
            _table(args.node, args.name)
    session = _Session(args.domain)
    try:
        if args.action in ("estop", "rearm"):
            # An e-stop is sent again until answered, a re-arm never (_Session.call).
            resend = args.action == "estop"
            return _trigger(session, f"/plant/{args.action}", args.wait, resend)
        if args.action == "status":
            return _status(session, args.wait)
        return _param(session, words, value, args.wait)
    finally:
        session.close()


class _Latches:
    """The plant side's latch as its safety topics carry it (the one-axis graph's
    /msbs/safety and the 6-DOF graph's /msbs/sixdof/safety): each topic's latest
    SafetyState and the steady clock of every message. TRANSIENT_LOCAL: the state at once."""

    def __init__(self, session: _Session) -> None:
        from msbs_graph.safety import SAFETY, SIXDOF_SAFETY, safety_qos
        from msbs_interfaces.msg import SafetyState

        self.latest: dict[str, tuple[float, Any]] = {}
        self.came: dict[str, list[float]] = {}
        for topic in (SAFETY, SIXDOF_SAFETY):
            session.node.create_subscription(SafetyState, topic, self._taker(topic), safety_qos())

    def _taker(self, topic: str) -> Callable[[Any], None]:
        def take(msg: Any) -> None:
            now = time.monotonic()
            self.latest[topic] = (now, msg)
            self.came.setdefault(topic, []).append(now)

        return take

    def since(self, t0: float) -> tuple[str, Any] | None:
        """The newest latch message (its topic, itself) of a plant still publishing after
        `t0`, or None. Two messages after `t0` on its topic: one alone can be the stored
        history of a plant already gone (TRANSIENT_LOCAL, from a graph cache that has not
        dropped it yet); a running plant publishes at each change and every second."""
        fresh = [
            (t, topic, m)
            for topic, (t, m) in self.latest.items()
            if sum(c > t0 for c in self.came[topic]) >= 2
        ]
        return max(fresh, key=lambda x: x[0])[1:] if fresh else None


def _trigger(session: _Session, service: str, wait: float, resend: bool) -> int:
    from std_srvs.srv import Trigger

    latches = _Latches(session)
    answer = session.call(Trigger, service, Trigger.Request(), wait, resend)
    if answer is None:
        if session.sent:  # taken, perhaps, and its answer lost: the latch says
            estop = service.endswith("estop")

            def done() -> bool:  # a repeat sent just before the request was served is not
                seen = latches.since(session.sent_at)
                return seen is not None and seen[1].estopped == estop

            session.spin_until(done, LATCH_WAIT_S)
            seen = latches.since(session.sent_at)
            if seen is not None:
                return _by_latch(service, session, seen)
        print(f"msbs: {session.unanswered(service, wait)}", file=sys.stderr)
        return 1
    if session.sent > 1:
        print(f"msbs: {service} answered after {session.sent} requests", file=sys.stderr)
    print(f"{service}: {answer.message}")
    return 0 if answer.success else 1


def _by_latch(service: str, session: _Session, seen: tuple[str, Any]) -> int:
    """The exit code of an unanswered e-stop or re-arm by the plant's latch after it."""
    topic, m = seen
    done = m.estopped if service.endswith("estop") else not m.estopped
    state = f"e-stopped ({m.reason})" if m.estopped else "armed"
    print(
        f"msbs: {service} did not answer ({session.sent} request"
        f"{'s' if session.sent != 1 else ''}, its answer lost?); {topic} says the plant is "
        f"{state} since",
        file=sys.stderr,
    )
    print(f"{service}: {'done' if done else 'not done'}: the plant is {state}")
    return 0 if done else 1


def _status(session: _Session, wait: float) -> int:
    from diagnostic_msgs.msg import DiagnosticArray

    from msbs_graph.qos import diagnostics_qos
    from msbs_graph.safety import SAFETY

    reports: dict[str, Any] = {}
    latches = _Latches(session)

    def on_diag(msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.hardware_id == "msbs":
                reports[st.name] = st

    session.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, diagnostics_qos())
    # Every node reports once a second: two seconds without a new node is the whole graph.
    seen = [0, time.monotonic()]

    def settled() -> bool:
        if len(reports) != seen[0]:
            seen[0], seen[1] = len(reports), time.monotonic()
        return bool(reports) and time.monotonic() - seen[1] > 2.0

    session.spin_until(settled, wait)
    if not reports:
        print(
            f"msbs status: no msbs node reported within {wait:g} s on DDS domain {session.domain}",
            file=sys.stderr,
        )
        return 1
    levels = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}
    for name, st in sorted(reports.items()):
        level = levels.get(st.level if isinstance(st.level, int) else st.level[0], "?")
        print(f"{name:>24}: {level:<5} {st.message}")
    for topic, (_, m) in sorted(latches.latest.items()):
        label = "plant latch" if topic == SAFETY else "6-DOF plant latch"
        print(f"{label:>24}: " + (f"e-stopped ({m.reason})" if m.estopped else "armed"))
    return 0


def _param(session: _Session, words: list[str], value: Value | None, wait: float) -> int:
    from rcl_interfaces.srv import GetParameters, SetParameters
    from rclpy.parameter import Parameter, parameter_value_to_python

    verb, node, name = words[0], words[1], words[2]
    if verb == "get":
        req = GetParameters.Request(names=[name])
        answer = session.call(GetParameters, f"/{node}/get_parameters", req, wait, resend=True)
        if answer is None:
            return _silent(session, node, wait)
        print(f"{node} {name} = {parameter_value_to_python(answer.values[0])!r}")
        return 0
    req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    answer = session.call(SetParameters, f"/{node}/set_parameters", req, wait)
    if answer is None:
        return _silent(session, node, wait)
    result = answer.results[0]
    if result.successful:
        print(f"{node} {name} = {value!r}: set")
        return 0
    print(f"msbs param: {node} refused {name}={value!r}: {result.reason}", file=sys.stderr)
    return 1


def _silent(session: _Session, node: str, wait: float) -> int:
    print(f"msbs param: {session.unanswered(f'node /{node}', wait)}", file=sys.stderr)
    return 1


ESTOP = Command(
    "estop",
    "latch the plant's e-stop of a running graph: 0 V on the coil until a re-arm",
    "msbs estop: latch the plant side's e-stop (/plant/estop) of the graph on the domain.",
)
REARM = Command(
    "rearm",
    "re-arm the plant of a running graph (refused while its controller is not answering)",
    "msbs rearm: ask the plant (/plant/rearm) to clear its latch; exit 1 when refused.",
)
STATUS = Command(
    "status",
    "each node's diagnostics level and message, one line each, and the plant's latch",
    "msbs status: the latest /diagnostics of every msbs node on the domain.",
)
PARAM = Command(
    "param",
    "get or set a node's parameter (checked against its spec, then by the node)",
    "msbs param get NODE NAME | msbs param set NODE NAME VALUE",
)
