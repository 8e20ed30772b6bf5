"""LoopNode: the base of every msbs loop node, assembled from the parts of msbs_graph.

A node subclasses `LoopNode`, names its ParamTable and fixed parameters, and gets, each
from the part that does that one job:

- validated run-time parameter changes (msbs_graph.parameters.NodeParameters);
- counted outlets (msbs_graph.endpoints.Outlet) and executed or polled inputs
  (msbs_graph.inputs.Inputs), lockstep-sequenced ones (msbs_graph.sequencer);
- state notes, logged once per change and burst-limited (msbs_graph.notes);
- a 1 Hz /diagnostics report (msbs_graph.diagnostics) and readiness reports
  (msbs_graph.readiness);
- periodic callbacks on the process's loop or a ROS timer (msbs_graph.timers);
- a refusal that ends the process (spin_nodes, exit 2) and a final report at close
  (msbs_graph.shutdown).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.qos import QoSProfile

from msbs.loop import lockstep
from msbs.params import ParamTable, Value
from msbs.runtime.timing import Ticker
from msbs_graph import timers
from msbs_graph.diagnostics import Diagnostics, Report
from msbs_graph.endpoints import Outlet, Polled
from msbs_graph.inputs import Inlet, Inputs
from msbs_graph.notes import ERROR, OK, WARN, Notes
from msbs_graph.parameters import GRAPH_PARAMS, NodeParameters
from msbs_graph.qos import publisher_qos
from msbs_graph.rclpy_typed import logger_of
from msbs_graph.readiness import Readiness
from msbs_graph.sequencer import sequence, sequence_fields
from msbs_graph.shutdown import ProcessMember, final_report, sent_text

__all__ = ["ERROR", "OK", "WARN", "LoopNode", "sequence_fields"]


class LoopNode(ProcessMember):
    """Base of the msbs loop nodes: parameters from `TABLE`, counted outlets, diagnostics.

    Subclasses set TABLE (a ParamTable including GRAPH_PARAMS), FIXED (names that cannot
    change after start-up), and implement `check_params`, `apply_params` and `report`.
    """

    TABLE: ParamTable
    FIXED: tuple[str, ...] = ()
    DIAGNOSTICS_PERIOD = 1.0
    # Whether the node's process may use Fast DDS shared memory: not a loop node's, where
    # a stopped reader could block its publish (msbs_graph.middleware, "Shared memory").
    SHARED_MEMORY = False
    # Set by spin_nodes while it builds and runs its nodes: the Tickers of its loop.
    process_tickers: list[Ticker] | None = None
    refused = False  # some node of this process called refuse()

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        # Node's keyword arguments (typed one by one there), passed through unchanged.
        super().__init__(node_name, **kwargs)
        fixed = set(self.FIXED) | set(GRAPH_PARAMS.names())
        self.params = NodeParameters(self, self.TABLE, fixed, self.check_params, self.apply_params)
        self.values = self.params.values
        self.lockstep = bool(self.values["lockstep"])
        # Lockstep time is the plant's step: each node stamps what it publishes (and its
        # diagnostics) with the header stamp of the step it handles, `stamp`, rather than
        # subscribing to /clock, which would cost every node a dispatch per step
        # (lockstep across processes 0.66x -> 0.79x real time). use_sim_time:=true works.
        self.stamp = (0, 0)
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.scheduling = "other"  # set by spin_nodes once the process is configured
        self.cpu_latency = "system"  # the cpu_dma_latency this process holds, if any
        self.tickers: list[Ticker] | None = LoopNode.process_tickers  # spin_nodes' list
        # Set by `refuse`: spin_nodes then ends the process with exit code 2.
        self.refusal: str | None = None
        self.notes = Notes(logger_of(self))
        self.outlets: list[Outlet] = []
        self.malformed = 0  # messages on any input that did not unpack (dropped)
        self.inputs = Inputs(self, self.lockstep, self._malformed)
        self.diagnostics = Diagnostics(
            self,
            self.DIAGNOSTICS_PERIOD,
            self.steady,
            self.report,
            self._common_fields,
            self._diagnostics_stamp,
            before=self.notes.flush,
        )
        self.readiness = Readiness(self, self.readiness_counts)

    # Subclass hooks.
    def check_params(self, new: dict[str, Value], changed: set[str]) -> str | None:
        """Why the would-be values `new` (with `changed` names) are refused, or None."""
        return None

    def apply_params(self, changed: set[str]) -> None:
        """Apply the accepted changes of `changed` (called between two cycles)."""
        raise NotImplementedError

    def report(self) -> Report:
        """(level, message, key values) for the diagnostics of this window."""
        raise NotImplementedError

    def lockstep_step(self, k: int, inputs: dict[str, Any]) -> bytes:
        """Compute and publish lockstep step k from its inputs; return what was sent."""
        raise NotImplementedError

    def lockstep_restart(self, k: int) -> None:
        """A late joiner goes back to step k: start the node's state afresh there."""
        raise NotImplementedError

    # The parts, as the nodes use them.
    def refuse(self, reason: str) -> None:
        """Refuse to run, after start-up (a peer's report showed this node's start-up
        parameters unsafe): logged, and spin_nodes exits 2 with `reason` as its line."""
        if self.refusal is None:
            self.refusal = reason
            LoopNode.refused = True
            logger_of(self).error(f"refusing to run: {reason}")

    def periodic(self, period_s: float, callback: Callable[[], None]) -> Any:
        """A steady periodic callback with cancel() (msbs_graph.timers.periodic)."""
        return timers.periodic(self, self.tickers, period_s, callback, self.steady)

    def note(self, key: str, value: object, text: str, level: bytes = OK) -> bool:
        """Log `text` once when the state `key` changes to `value` (msbs_graph.notes)."""
        return self.notes.note(key, value, text, level)

    @property
    def _states(self) -> dict[str, object]:
        # The noted states by key (the hardware bridge reads a few of them).
        return self.notes.states

    def outlet(self, msg_type: type, topic: str) -> Outlet:
        """A counted publisher on `topic` with the publishers' QoS."""
        out = Outlet(self.create_publisher(msg_type, topic, publisher_qos()), topic)
        self.outlets.append(out)
        return out

    def inlet(
        self,
        msg_type: type,
        topic: str,
        callback: Callable[[Any], None],
        qos: QoSProfile | None = None,
    ) -> Inlet:
        """An executed input (msbs_graph.inputs.Inputs.inlet)."""
        return self.inputs.inlet(msg_type, topic, callback, qos)

    def polled(self, msg_type: type, topic: str, qos: QoSProfile | None = None) -> Polled:
        """An input read with take() when the node needs it, never executed."""
        return self.inputs.polled(msg_type, topic, qos)

    def sequenced(
        self, inputs: Mapping[str, tuple[type, str, int]], out: Outlet, lead: int = 1
    ) -> lockstep.Sequencer:
        """Lockstep inputs through a Sequencer (msbs_graph.sequencer.sequence): each step
        to `lockstep_step`, a resend of a step's output on `out`, a late joiner going
        back to `lockstep_restart`."""
        return sequence(
            self.inlet, inputs, self.lockstep_step, self.lockstep_restart, out.publish, lead
        )

    def readiness_counts(self) -> dict[str, int]:
        """Matched endpoints: writers of each input (`in:`), readers of each outlet
        (`out:`), as the plant's start-up check reads them (msbs.topics)."""
        counts = self.inputs.counts()
        for o in self.outlets:
            counts["out:" + o.topic] = o.matched_readers()  # in-process readers too
        return counts

    def sent_text(self) -> str:
        """What each outlet sent, as `topic=count` words."""
        return sent_text(self.outlets)

    def _malformed(self, topic: str, exc: Exception) -> None:
        self.malformed += 1
        self.note("malformed", str(exc), f"dropped a malformed message on {topic}: {exc}", WARN)

    def _common_fields(self) -> Iterator[tuple[str, str]]:
        # What every loop node's report has after its own fields.
        yield "scheduling", self.scheduling
        yield "cpu_dma_latency", self.cpu_latency
        yield "malformed_messages", str(self.malformed)
        for o in self.outlets:
            yield "sent:" + o.topic, str(o.sent)

    def _diagnostics_stamp(self) -> tuple[int, int] | None:
        if self.lockstep and not self.get_parameter("use_sim_time").value:
            return self.stamp
        return None  # the node's clock

    def _diagnose(self) -> None:
        """Publish the diagnostics report now (besides the 1 Hz timer's)."""
        self.diagnostics.publish()

    def close(self) -> None:
        """Final report (msbs_graph.shutdown.final_report) while the context is valid."""
        final_report(self, self.outlets, self.diagnostics)

    def destroy_node(self) -> None:
        """Destroy the node and its hidden input node."""
        self.inputs.destroy()
        super().destroy_node()
