"""Parameters on the ROS side: GRAPH_PARAMS (the graph's own), descriptors from the
core specs (msbs.params), NodeParameters (declare, validate on set, apply), and
the checks of what a user passed with -p or --params-file."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterException,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from msbs.params import (
    DEFAULT_PRESET,
    PRESETS,
    ParamError,
    ParamSpec,
    ParamTable,
    Value,
    check_preset,
    did_you_mean,
    spec,
)
from msbs_graph.rclpy_typed import logger_of, parameter

# Publishers keep enough history that a RELIABLE recorder that stalls for ~2 s at 2 kHz

# Parameters of the graph itself (not of any model), on every loop node.
GRAPH_PARAMS = ParamTable(
    (
        spec(
            "lockstep",
            "",
            False,
            None,
            None,
            "deterministic mode: the plant advances one period only when the command for the "
            "current step has arrived; the plant publishes /clock (sim time) and every "
            "message and diagnostic is stamped with the sim time of its step",
        ),
        spec(
            "executor",
            "",
            "events",
            None,
            None,
            "events: rclpy.experimental.EventsExecutor (fast); single: SingleThreadedExecutor",
            ("events", "single"),
        ),
        spec(
            "thread_priority",
            "",
            0,
            0,
            99,
            "1-99: SCHED_FIFO at this priority for every thread of the node's process, as "
            "ros2_control's controller_manager asks (needs CAP_SYS_NICE or an RLIMIT_RTPRIO "
            "this high, else one warning and normal scheduling); 0: normal scheduling. A "
            "lockstep run takes it only when given explicitly (it is not paced: "
            "docs/graph.md, Real-time scheduling)",
        ),
        spec(
            "lock_memory",
            "",
            False,
            None,
            None,
            "mlockall the node's process, so the loop never waits for a page fault",
        ),
        spec(
            "cpu_dma_latency",
            "us",
            -1,
            -1,
            1_000_000,
            ">= 0: hold /dev/cpu_dma_latency at this while the process runs, released when it "
            "ends however it ends (0: CPUs poll instead of sleeping when idle, so a woken loop "
            "thread runs within ~25 us instead of ~130 us on a VM, at the cost of busy idle "
            "CPUs; needs write access to the device, else one warning); -1: leave the CPUs' "
            "idle states alone. A lockstep run takes it only when given explicitly",
        ),
    )
)


# ---------------------------------------------------------------------------- parameters


def descriptor(s: ParamSpec, read_only: bool = False) -> ParameterDescriptor:
    """A ParameterDescriptor from a core spec: description, unit, range, read-only."""
    unit = f" [{s.unit}]" if s.unit else ""
    d = ParameterDescriptor(
        name=s.name,
        description=f"{s.description}{unit}",
        additional_constraints=("fixed after start-up; " if read_only else "")
        + f"allowed {s.range_text()}",
        read_only=read_only,
    )
    kind = s.kind
    if kind is float and s.lo is not None and s.hi is not None:
        d.floating_point_range = [
            FloatingPointRange(from_value=float(s.lo), to_value=float(s.hi), step=0.0)
        ]
    elif kind is int and s.lo is not None and s.hi is not None:
        d.integer_range = [IntegerRange(from_value=int(s.lo), to_value=int(s.hi), step=1)]
    return d


class NodeParameters:
    """Declares `table` on `node` with the defaults of its `preset` parameter, keeps the
    validated values in `values`, and handles run-time changes.

    A change is validated in the on-set callback (each value by its spec, then the whole
    would-be set by `check`, which returns a reason to refuse or None); a refused change
    leaves every value unchanged and ros2 param set prints the reason. Accepted changes are
    applied in the post-set callback through `apply(changed_names)`, between two cycles of
    a single-threaded executor, so they take effect from the next cycle.
    """

    def __init__(
        self,
        node: Node,
        table: ParamTable,
        fixed: Iterable[str] = (),
        check: Callable[[dict[str, Value], set[str]], str | None] | None = None,
        apply: Callable[[set[str]], None] | None = None,
    ) -> None:
        self.node = node
        self.table = table
        self.fixed = frozenset(fixed)
        self.check = check
        self.apply = apply
        preset_spec = spec(
            "preset",
            "",
            DEFAULT_PRESET,
            None,
            None,
            "parameter preset: picks every other parameter's default",
            PRESETS,
        )
        preset = str(self._declare(preset_spec, DEFAULT_PRESET, True))
        check_preset(preset)
        self.preset = preset
        # The names given explicitly (-p, a params file, parameter_overrides).
        self.given = frozenset(_overrides(node))
        self.values: dict[str, Value] = {}
        for s in table:
            self.values[s.name] = self._declare(s, s.default_for(preset), s.name in self.fixed)
        check_overrides(node)
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._applied)

    def _declare(self, s: ParamSpec, default: Value, read_only: bool) -> Value:
        given = _overrides(self.node).get(s.name)
        exact = False
        if s.kind is float and given is not None and given.type_ == Parameter.Type.INTEGER:
            # `k_p: 500` in a params file, `-p k_p:=500`: the number meant, as a double (rcl
            # types it an integer, which a double parameter would refuse).
            default, exact = float(given.value), True
        try:
            p = self.node.declare_parameter(
                s.name, default, descriptor(s, read_only), ignore_override=exact
            )
        except InvalidParameterTypeException:
            raise ParamError(
                f"{s.name}: wrong type of value, expected {s.kind.__name__} ({s.range_text()})"
            ) from None
        except (InvalidParameterValueException, ParameterException):
            raise ParamError(f"{s.name}: value is out of range: allowed {s.range_text()}") from None
        return s.check(p.value)

    def __getitem__(self, name: str) -> Value:
        return self.values[name]

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        new = dict(self.values)
        changed: set[str] = set()
        for p in params:
            if p.name not in self.table:
                continue
            try:
                new[p.name] = self.table[p.name].check(p.value)
            except ParamError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            if new[p.name] != self.values[p.name]:
                changed.add(p.name)
        if changed and self.check is not None:
            reason = self.check(new, changed)
            if reason:
                logger_of(self.node).warning(f"refused {', '.join(sorted(changed))}: {reason}")
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _applied(self, params: list[Parameter]) -> None:
        changed: set[str] = set()
        for p in params:
            if p.name in self.table:
                value = self.table[p.name].check(p.value)
                if value != self.values[p.name]:
                    self.values[p.name] = value
                    changed.add(p.name)
        if changed:
            text = ", ".join(f"{n}={self.values[n]!r}" for n in sorted(changed))
            logger_of(self.node).info(f"parameters changed: {text}")
            if self.apply is not None:
                self.apply(changed)


def _overrides(node: Node) -> Mapping[str, Parameter]:
    # rclpy keeps a node's -p / --params-file / parameter_overrides values here and has
    # no public accessor for them.
    return getattr(node, "_parameter_overrides", {})


def check_overrides(node: Node) -> None:
    """Refuse, with ParamError naming it and the close declared names, a parameter given
    to `node` (-p, --params-file, parameter_overrides) that neither it nor any other msbs
    node class loaded in this process declares: rclpy would silently ignore it, and
    `-p kp:=5.0` would run with the default k_p. Other loop nodes' names pass, since a
    composed process (loop_container) gives its -p to every node it holds."""
    given = set(_overrides(node))
    unknown = sorted(
        n for n in given if not node.has_parameter(n) and not n.startswith("qos_overrides.")
    )
    if not unknown:
        return
    known = {"preset"}
    classes = list(Node.__subclasses__())
    while classes:
        cls = classes.pop()
        classes += cls.__subclasses__()
        if (table := getattr(cls, "TABLE", None)) is not None:
            known.update(table.names())
    if unknown := [n for n in unknown if n not in known]:
        declared = [
            n for n in node.get_parameters_by_prefix("") if not n.startswith("qos_overrides.")
        ]
        raise ParamError(
            "; ".join(
                f"unknown parameter {n!r} for node {node.get_name()}{did_you_mean(n, declared)}"
                for n in unknown
            )
        )


# Texts that rcl's YAML reading of `-p name:=value` takes for another type (or none).
_NOT_TEXT = frozenset(
    ("", "~", "null", "true", "false", "yes", "no", "on", "off", "y", "n", ".nan", ".inf")
)


def ros_value(value: Value) -> str:
    """`value` as a `-p name:=value` literal rcl parses back to the same type.

    A text rcl would read as another type is quoted: an empty one (`-p calibration_file:=`
    is a parse error: a file from `msbs run --write-params` failed to run back), one that
    reads as a bool, a null or a number."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)  # always has '.' or 'e': parsed as a double, never an integer
    if isinstance(value, str) and (value.lower() in _NOT_TEXT or _is_number(value)):
        return "'" + value.replace("'", "''") + "'"
    return str(value)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def overrides(values: Mapping[str, Value]) -> list[Parameter]:
    """`parameter_overrides` for building a node in-process from a settings dict."""
    return [parameter(name, value) for name, value in values.items()]
