"""msbs_graph: the rclpy layer every msbs node shares.

One piece of code per idea, so the plant, sensor, estimator, controller and balance nodes
(and the hardware bridge) cannot drift apart:

- `qos`: the QoS profiles of publishers, control-path inputs and diagnostics;
- `parameters`: GRAPH_PARAMS and NodeParameters (declared from msbs.params tables,
  validated on set, applied between cycles);
- `endpoints`: counted outlets and polled (taken, never executed) inputs;
- `loop_node`: LoopNode, the base class, assembled from the parts below;
- `inputs`: a node's executed and polled inputs, the sample-index gate and the position
  sample the estimator and the controller act on;
- `sequencer`: lockstep inputs through msbs.loop.lockstep's Sequencer;
- `notes`: state changes logged once per change, burst-limited (msbs.runtime.burst);
- `diagnostics`: a node's 1 Hz /diagnostics report;
- `readiness`: matched-endpoint reports and the plant's start gate;
- `lockstep_watch`: the lockstep plant's progress watch (timeout, note, resend);
- `timers`: a periodic callback on the process's loop or a ROS timer;
- `shutdown`: the process member contract and a loop node's final report;
- `loop_values`: every loop node's parameter values, latched for the whole-loop check;
- `loop_guard`: the whole-loop check's wiring the estimator and controller share;
- `safety`: the e-stop topic and its QoS;
- `coil_intake`: the simulated plants' command intake around the coil guard (offer,
  the latch notes and its publication, ~/estop and ~/rearm);
- `wire`: the CDR codec of the loop messages (serialized take and publish);
- `process`: the one process main of every node executable (executor choice, real-time
  set-up, the spin loop);
- `middleware`: the Fast DDS profile (discovery and heartbeat periods) every process loads.
- `rclpy_typed`: typed doors onto the rclpy calls rclpy leaves unannotated (QoSProfile,
  get_logger, destroy_node, Parameter), so the layer is checked with mypy --strict.

Layer rule (docs/architecture.md): imports rclpy, ROS messages and msbs only.
"""

from msbs_graph import middleware
from msbs_graph.endpoints import Outlet, Polled
from msbs_graph.loop_node import LoopNode
from msbs_graph.notes import ERROR, OK, WARN
from msbs_graph.parameters import GRAPH_PARAMS, NodeParameters, overrides, ros_value
from msbs_graph.process import configure_process, main_for, make_executor, spin_nodes
from msbs_graph.qos import PUBLISH_DEPTH, diagnostics_qos, input_qos, publisher_qos
from msbs_graph.sequencer import sequence_fields
from msbs_graph.shutdown import ProcessMember

__all__ = [
    "ERROR",
    "GRAPH_PARAMS",
    "OK",
    "PUBLISH_DEPTH",
    "WARN",
    "LoopNode",
    "NodeParameters",
    "Outlet",
    "Polled",
    "ProcessMember",
    "configure_process",
    "diagnostics_qos",
    "input_qos",
    "main_for",
    "make_executor",
    "middleware",
    "overrides",
    "publisher_qos",
    "ros_value",
    "sequence_fields",
    "spin_nodes",
]
