"""Run the ROS node graph, by default one process per node exactly as `ros2 run` starts
them (install/lib/<pkg>/<exe> --ros-args -p name:=value ...), or composed into fewer
processes (--compose pairs|all: `loop_container`), for a given time; then stop the nodes
(SIGINT, then SIGTERM/SIGKILL after a grace period) and summarise the run. For a 2 kHz
loop that holds its period: --compose all --set thread_priority=80 --set
cpu_dma_latency=0 (docs/graph.md, "Real-time scheduling").

The plant stops stepping after --duration of simulated time; in real time that takes
about --duration of wall time, in lockstep as long as the machine needs. The runner
watches the graph with its own subscriber (every plant state, every CCD sample, the
estimates and the nodes' /diagnostics) and computes the same metrics as `msbs sim`.

The graph runs on a DDS domain of its own, claimed for the run (so two runs on one
machine never see each other), with discovery on localhost, unless ROS_DOMAIN_ID or
ROS_AUTOMATIC_DISCOVERY_RANGE is set; the domain is printed (docs/graph.md, "Across hosts").
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from pathlib import Path
from typing import Any

from msbs_controller.params import CONTROLLER_MODES
from msbs_core import topics
from msbs_plant.disturbance import SCENARIOS
from msbs_core.params import PRESETS, ParamError, ParamTable, Value, parse_assignment

from msbs_bringup import choices, domain, metrics
from msbs_bringup.processes import NodeProcess, RunError, executable, stop_all
from msbs_bringup.progress import Progress
from msbs_bringup.simulator import ALL_PARAMS, check_duration, settings

HELP = "run the ROS node graph as separate processes (real time or lockstep)"
EPILOG = choices.epilog(SCENARIOS, CONTROLLER_MODES)

# (package, executable, node name, module:class) of the loop, in start order.
NODES = (
    ("msbs_plant", "plant_sim", "plant", "msbs_plant.plant_node:PlantNode"),
    ("msbs_plant", "ccd_sensor", "ccd_sensor", "msbs_plant.ccd_node:CcdNode"),
    ("msbs_estimator", "disturbance_estimator", "disturbance_estimator",
     "msbs_estimator.estimator_node:EstimatorNode"),
    ("msbs_controller", "dfcf_controller", "controller",
     "msbs_controller.controller_node:ControllerNode"),
    # Not in the loop: reads the estimates, the plant never waits for it.
    ("msbs_balance", "balance", "balance", "msbs_balance.balance_node:BalanceNode"),
)
# --compose: the node names of each process. "pairs" is the rig split: the plant side
# (plant + CCD; on a rig, the hardware bridge) and the control side (estimator +
# controller), one process hop per direction; "all" is the whole loop in one process.
LAYOUTS: dict[str, tuple[tuple[str, ...], ...]] = {
    "none": (("plant",), ("ccd_sensor",), ("disturbance_estimator",), ("controller",),
             ("balance",)),
    "pairs": (("plant", "ccd_sensor"), ("disturbance_estimator", "controller"), ("balance",)),
    "all": (("plant", "ccd_sensor", "disturbance_estimator", "controller"), ("balance",)),
}
# The balance has a process of its own in every layout: it never takes the loop's time.
START_TIMEOUT_S = 60.0  # until the plant publishes step 0
MONITOR = "msbs_run_monitor"  # the runner's own node
DRAIN_TIMEOUT_S = 60.0  # for the recorder to take what the stopped nodes sent
RECORDING_FILE = "msbs-recording.json"
GRACE_S = 5.0


def node_classes() -> dict[str, Any]:
    """Node name -> its node class (imports rclpy), to build the graph in-process."""
    import importlib

    out = {}
    for _pkg, _exe, name, target in NODES:
        module, cls = target.split(":")
        out[name] = getattr(importlib.import_module(module), cls)
    return out


def node_tables() -> dict[str, ParamTable]:
    """Node name -> the parameter table its node class declares."""
    return {name: cls.TABLE for name, cls in node_classes().items()}


def node_parameters(values: dict[str, object], extra: dict[str, object] | None = None,
                    full: bool = False) -> dict[str, dict[str, Value]]:
    """Per node, the parameters that differ from the node's preset defaults (plus the
    preset; every parameter if `full`): what `--ros-args -p` gets, or
    `parameter_overrides` in-process.

    `values` is a `simulator.settings()` dict; `extra` holds node-only parameters
    (lockstep, executor, stale_timeout, ...), each validated by the spec of a node that
    declares it."""
    tables = node_tables()
    preset = str(values["preset"])
    extra = dict(extra or {})
    for name in extra:
        if not any(name in t for t in tables.values()):
            known = sorted({n for t in tables.values() for n in t.names()}
                           - set(ALL_PARAMS.names()))
            raise ParamError(f"unknown parameter {name!r}; besides the model's, the nodes "
                             f"take: {', '.join(known)}")
    out: dict[str, dict[str, Value]] = {}
    for node, table in tables.items():
        params: dict[str, Value] = {"preset": preset}
        for s in table:
            if s.name in extra:
                v = s.check(extra[s.name])
            elif s.name in values:
                v = s.check(values[s.name])
            elif full:
                v = s.default_for(preset)
            else:
                continue
            if full or v != s.default_for(preset):
                params[s.name] = v
        out[node] = params
    return out


def params_yaml(params: dict[str, dict[str, Value]], title: str) -> str:
    """A `--params-file` document with one section per node."""
    import yaml

    doc = {node: {"ros__parameters": p} for node, p in params.items()}
    return (f"# {title}\n# Written by msbs run --write-params (tests/test_nodes.py checks the "
            "shipped files\n# in msbs_bringup/config against the core tables).\n"
            + yaml.safe_dump(doc, sort_keys=False, default_flow_style=False))


def commands(params: dict[str, dict[str, Value]], compose: str = "none"
             ) -> list[tuple[str, list[str]]]:
    """(process, argv) for each process of the `compose` layout: a node alone as
    `ros2 run <pkg> <exe> --ros-args -p ...`, several as `ros2 run msbs_bringup
    loop_container --nodes a,b --ros-args -p ...` with the union of their parameters
    (the nodes agree on every name they share)."""
    from msbs_graph.parameters import ros_value

    where = {name: (pkg, exe) for pkg, exe, name, _target in NODES}
    out = []
    for group in LAYOUTS[compose]:
        if len(group) == 1:
            argv = [str(executable(*where[group[0]])), "--ros-args"]
        else:
            argv = [str(executable("msbs_bringup", "loop_container")), "--nodes",
                    ",".join(group), "--ros-args"]
        merged: dict[str, Value] = {}
        for name in group:
            for k, v in params[name].items():
                if merged.setdefault(k, v) != v:
                    raise RunError(f"{'+'.join(group)}: nodes disagree on {k} "
                                   f"({merged[k]!r} vs {v!r}); run them apart")
        for k, v in merged.items():
            argv += ["-p", f"{k}:={ros_value(v)}"]
        out.append(("+".join(group), argv))
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="paper-sim", choices=PRESETS,
                   help="parameter set: paper-sim (the paper's simulation) or rig")
    p.add_argument("--scenario", default="square", choices=tuple(SCENARIOS),
                   help="disturbance load (below)")
    p.add_argument("--controller", default="dfcf", choices=tuple(CONTROLLER_MODES),
                   help="estimator and compensation (below)")
    p.add_argument("--duration", type=float, default=5.0,
                   help="simulated seconds, at most 600 (every sample is kept)")
    p.add_argument("--lockstep", action="store_true",
                   help="deterministic: the plant waits for each command (sim time)")
    p.add_argument("--seed", type=int, help="seed of the sensor noise and random profiles")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="any model or node parameter (repeatable)")
    p.add_argument("--compose", choices=tuple(LAYOUTS), default="none",
                   help="none: one process per node (as ros2 run); pairs: plant+CCD and "
                        "estimator+controller, two processes; all: the loop in one process")
    p.add_argument("--executor", choices=("events", "single"), default="events",
                   help="executor of every node (single: SingleThreadedExecutor)")
    p.add_argument("--bag", metavar="DIR", help="record every /msbs topic to this bag")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), help="bag storage")
    p.add_argument("--timeout", type=float,
                   help="wall seconds (> 0) after step 0 before giving up (default: 30 + 20 x "
                        "duration)")
    p.add_argument("--quiet", action="store_true",
                   help="node logs to log/msbs-run/<node>.log (the path is printed)")
    p.add_argument("--dry-run", action="store_true", help="print the commands and exit")
    p.add_argument("--write-params", metavar="YAML",
                   help="write every node's parameters for these settings as a ros2 "
                        "--params-file and exit")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--respawn", action="store_true",
                   help="start a loop process that exits again (not the plant's), as "
                        "launch's respawn=True; it rejoins the run (lockstep: the summary "
                        "says where, and the run no longer equals msbs sim)")


def split_overrides(args: argparse.Namespace) -> tuple[dict[str, object], dict[str, object]]:
    """(model overrides for settings(), node-only parameters)."""
    model: dict[str, object] = {}
    extra: dict[str, object] = {"lockstep": bool(args.lockstep), "executor": args.executor,
                                "duration": args.duration}
    for text in args.set:
        name, value = parse_assignment(text)
        (model if name in ALL_PARAMS else extra)[name] = value
    if args.seed is not None:
        model.setdefault("sensor_seed", args.seed)
        model.setdefault("disturbance_seed", args.seed)
    return model, extra


class Monitor:
    """The runner's own view of the run: every state (and estimate, when the metrics use
    it), taken in batches (a callback per message at 2 kHz would load the machine the loop
    runs on), and the nodes' /diagnostics, which give the CCD stream's counts and rates."""

    def __init__(self, context: Any, dt: float, estimates: bool) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from msbs_interfaces.msg import DisturbanceEstimate, PlantState
        import msbs_graph as graph
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        self.node = rclpy.create_node(MONITOR, context=context,
                                      enable_rosout=False, start_parameter_services=False)
        self.passive = rclpy.create_node("_msbs_run_monitor_inputs", context=context,
                                         enable_rosout=False, start_parameter_services=False)
        self.dt = dt
        self.x: dict[int, float] = {}
        self.f_d: dict[int, float] = {}
        self.u: dict[int, float] = {}
        self.in_gap = True
        self.f_hat: dict[int, float] = {}
        self.first_wall: float | None = None
        self.last_wall = 0.0
        self.last_step = -1
        self.diagnostics: dict[str, dict[str, str]] = {}
        # 2.5 s of samples at 2 kHz between two polls is more than the runner ever waits.
        self._qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                               reliability=ReliabilityPolicy.RELIABLE)
        self._wanted = [(PlantState, topics.STATE, self._state)]
        if estimates:
            self._wanted.append((DisturbanceEstimate, topics.ESTIMATE, self._estimate))
        self.inputs: list[tuple[Any, Any]] = []
        self.diag_sub = self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS,
                                                      self._diag, graph.diagnostics_qos())
        from msbs_graph.readiness import Readiness, ReadinessBoard

        self.taken: dict[str, int] = {topic: 0 for _t, topic, _h in self._wanted}
        self.readiness = Readiness(self.node, self.readiness_counts)
        self.board = ReadinessBoard(self.node)

    def readiness_counts(self) -> dict[str, int]:
        """What the plant's start and lockstep pace wait on (msbs_core.topics): the
        topics this monitor reads, matched or not yet, and how many it has taken."""
        matched = {sub.sub.topic_name: sub.get_publisher_count() for sub, _h in self.inputs}
        out = {"in:" + t: matched.get(t, 0) for t in self.taken}
        out.update(("taken:" + t, n) for t, n in self.taken.items())
        return out

    def poll(self) -> None:
        if not self.inputs and self.diag_sub.get_publisher_count() >= len(NODES):
            # Subscribe to the state only once every loop node's /diagnostics writer is
            # matched here: the plant starts when the state has its monitor subscriber, so
            # no node's report can be lost to discovery that completes late (on a loaded
            # machine the controller's endpoints were found seconds after the others').
            import msbs_graph as graph

            self.inputs = [(graph.Polled(self.passive, t, topic, self._qos), handle)
                           for t, topic, handle in self._wanted]
        for sub, handle in self.inputs:
            n = 0
            while (m := sub.take()) is not None:
                handle(m)
                n += 1
            self.taken[sub.sub.topic_name] += n

    def close(self) -> None:
        self.passive.destroy_node()
        self.node.destroy_node()

    def _state(self, m: Any) -> None:
        now = time.monotonic()
        if self.first_wall is None:
            self.first_wall = now
        self.last_wall = now
        self.x[m.step] = m.position
        self.f_d[m.step] = m.disturbance
        self.u[m.step] = m.voltage
        self.in_gap = self.in_gap and m.in_gap
        self.last_step = max(self.last_step, m.step)

    def _estimate(self, m: Any) -> None:
        self.f_hat[m.sample_index] = m.disturbance_estimate

    def _diag(self, m: Any) -> None:
        for st in m.status:
            self.diagnostics[st.name] = {kv.key: kv.value for kv in st.values}

    def summary(self, values: dict[str, object], last_step: int) -> dict[str, object]:
        """The shared metrics and the run's verdicts: `held_in_gap` (every state in the
        gap), `complete` (every step 0..last_step seen: a run stopped early is not),
        `small_signal_stable` (the settings' linearised loop); in real time also the share
        of commands that reached the plant in their period and the safe-output cycles."""
        steps = sorted(self.x)
        t = [k * self.dt for k in steps]
        x = [self.x[k] for k in steps]
        f_d = [self.f_d[k] for k in steps]
        complete = bool(steps) and len(steps) == steps[-1] + 1 and steps[-1] >= last_step
        f_hat = None  # as SimResult.metrics: the estimate error only where it is used
        if values["compensation"] != "none":
            f_hat = [self.f_hat.get(k, math.nan) for k in steps]
        # No state follows the final period: its voltage is not seen here and the
        # effort holds the one before (a bag has the last command: msbs report is exact).
        voltage = metrics.applied_voltage(steps, [self.u[k] for k in steps])
        out = metrics.compute(t, x, float(values["target"]), f_d, f_hat,  # type: ignore[arg-type]
                              voltage=voltage, u_max=float(values["u_max"]),  # type: ignore[arg-type]
                              dt=self.dt)
        from msbs_controller.stability import spectral_radius

        out["small_signal_stable"] = spectral_radius(values) < 1.0
        wall = self.last_wall - self.first_wall if self.first_wall is not None else 0.0
        out.update(steps=len(steps), planned_steps=last_step + 1, complete=complete,
                   held_in_gap=self.in_gap,
                   x_min_m=min(x) if x else None, x_max_m=max(x) if x else None,
                   sim_s=len(steps) * self.dt, wall_s=wall,
                   steps_per_s=(len(steps) - 1) / wall if wall > 0 else None)
        # The CCD stream, from the nodes' own counts: sent by the CCD, taken by the
        # controller (its rate is the stream's arrival rate at the controller).
        ccd = self._diag_of("ccd_sensor")
        ctl = self._diag_of("controller")
        out.update(positions_sent=_num(ccd.get("sent:/msbs/ccd/position")),
                   positions_controlled=_num(ctl.get("cycles")),
                   position_rate_hz=_num(ctl.get("mean_rate_hz")))
        # Only from reports that cover the whole run: on a loaded machine a node's last
        # /diagnostics may not arrive, and an early report's counts would understate.
        plant = self._diag_of("plant")
        seen = steps[-1] if steps else 0
        stepped = _num(plant.get("step"))  # the plant's own count of steps taken
        late = _num(plant.get("late_commands"))
        final = stepped is not None and late is not None and steps and stepped >= seen
        out["commands_in_time_pct"] = (100.0 * (stepped - late) / stepped  # type: ignore[operator]
                                       if final else None)
        # The controller's count: includes the watchdog's 0 V after the plant stopped.
        final_ctl = _num(ctl.get("sample")) is not None and int(ctl["sample"]) >= seen - 1
        out["safe_output_cycles"] = _num(ctl.get("safe_cycles")) if final_ctl else None
        # The metrics above are the monitor's view: say so when it missed states (a real-
        # time runner starved of CPU), rather than report part of the run as all of it.
        sent = _num(self._diag_of("plant").get("sent:" + topics.STATE))
        if isinstance(sent, int) and sent > len(steps):
            out["monitor_missed_states"] = sent - len(steps)
        return out

    def _diag_of(self, node: str) -> dict[str, str]:
        for name, kv in self.diagnostics.items():
            if name.rsplit("/", 1)[-1] == node:
                return kv
        return {}


def _num(text: str | None) -> float | int | None:
    if text is None:
        return None
    try:
        return int(text)
    except ValueError:
        return float(text)


def _node_lines(diag: dict[str, dict[str, str]]) -> dict[str, dict[str, str]]:
    keep = ("mean_rate_hz", "deadline_misses", "late_commands", "lockstep_timeouts",
            "skipped_samples", "stale_events", "invalid_samples", "saturated_cycles",
            "safe_cycles", "scheduling", "cpu_dma_latency", "jitter_p99_us", "jitter_max_us",
            "malformed_messages", "step", "sample", "lockstep_resends", "monitor_waits",
            "resent_outputs", "joined_late", "joined_at_step", "rejoin_resets",
            # the balance's quality
            "withheld_readings", "lost_samples", "unbridged_gaps", "noise_pct_fs")
    out = {}
    for name, kv in sorted(diag.items()):
        out[name] = {k: v for k, v in kv.items()
                     if k in keep or k.startswith(("sent:", "loop_", "sample_to_command_"))}
    return out


def check_arguments(args: argparse.Namespace, values: dict[str, object]) -> None:
    """Refuse, with ParamError naming the option, a --duration, --timeout or
    --write-params that the run could not use (before anything starts)."""
    check_duration(args.duration, float(values["control_period"]))  # type: ignore[arg-type]
    if args.timeout is not None and not (args.timeout > 0 and math.isfinite(args.timeout)):
        raise ParamError(f"--timeout {args.timeout:g}: must be a positive number of wall "
                         "seconds")
    if args.write_params:
        path = Path(args.write_params)
        if path.is_dir():
            raise ParamError(f"--write-params {path}: is a directory; give a file name")
        if not path.parent.is_dir():
            raise ParamError(f"--write-params {path}: its folder {path.parent} does not "
                             "exist")


def run(args: argparse.Namespace) -> int:
    model, extra = split_overrides(args)
    values = settings(args.preset, args.scenario, args.controller, model)
    check_arguments(args, values)
    # Step 0 waits for the runner's monitor, the balance and the recorder (msbs_core.topics).
    extra["wait_for"] = MONITOR + ",balance" + (",recorder" if args.bag else "")
    if args.write_params:
        full = node_parameters(values, {k: v for k, v in extra.items()
                                        if k not in ("wait_for", "duration")}, full=True)
        title = (f"msbs parameters: preset {args.preset}, scenario {args.scenario}, "
                 f"controller {args.controller}" + (", lockstep" if args.lockstep else ""))
        try:
            Path(args.write_params).write_text(params_yaml(full, title))
        except OSError as exc:
            raise ParamError(f"--write-params {args.write_params}: {exc.strerror}") from None
        print(f"msbs run: wrote {args.write_params}: {title}; "
              + ", ".join(f"{n} ({len(p)} parameters)" for n, p in full.items()))
        return 0
    params = node_parameters(values, extra)
    try:
        cmds = commands(params, args.compose)
        recorder = None
        if args.bag:
            recorder = _recorder_argv(args)
    except RunError as exc:
        print(f"msbs run: {exc}", file=sys.stderr)
        return 2
    if args.dry_run:
        for _name, argv in ([("recorder", recorder)] if recorder else []) + cmds:
            print(" ".join(argv))
        return 0
    # What the bag will say produced it: every node's parameters as it starts.
    provenance = node_parameters(values, extra, full=True) if recorder else None
    # The graph's own DDS domain (or the user's ROS_DOMAIN_ID), exported before the
    # runner's context and the node processes exist; held until this process exits.
    args.dds = domain.claim()
    args.dds.apply()
    print(f"msbs run: DDS domain {args.dds.describe()}", file=sys.stderr)
    with args.dds:
        return _run(args, values, cmds, recorder, provenance)


def _recorder_argv(args: argparse.Namespace) -> list[str]:
    try:
        import msbs_bringup.recorder_node  # noqa: F401 - it must exist to be started
    except ImportError:
        raise RunError("--bag needs the recorder (msbs_bringup.recorder_node), which is not "
                       "installed yet") from None
    bag = Path(args.bag)
    if bag.exists():
        raise RunError(f"--bag {bag}: exists already; choose a new directory")
    if not bag.parent.is_dir():
        raise RunError(f"--bag {bag}: its parent directory {bag.parent} does not exist")
    argv = [str(executable("msbs_bringup", "recorder")), "--ros-args",
            "-p", f"output:={bag}", "-p", "discovery_period:=0.2"]
    if args.storage:
        argv += ["-p", f"storage:={args.storage}"]
    if args.lockstep:
        argv += ["-p", "use_sim_time:=true"]
    return argv


def _run(args: argparse.Namespace, values: dict[str, object],
         cmds: list[tuple[str, list[str]]], recorder: list[str] | None,
         provenance: dict[str, dict[str, Value]] | None = None) -> int:
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    from msbs_graph.process import make_executor

    dt = float(values["control_period"])  # type: ignore[arg-type]
    last_step = round(args.duration / dt) - 1
    stop: list[int] = []
    old = {s: signal.signal(s, lambda n, _f: stop.append(n))
           for s in (signal.SIGINT, signal.SIGTERM)}
    logs = None
    if args.quiet:
        logs = Path("log") / "msbs-run"
        logs.mkdir(parents=True, exist_ok=True)
        print(f"msbs run: node logs in {logs.resolve()}/<node>.log", file=sys.stderr)
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    monitor = Monitor(context, dt, values["compensation"] != "none")
    executor = make_executor("events", context)
    executor.add_node(monitor.node)  # type: ignore[attr-defined]

    def spin(seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            executor.spin_once(timeout_sec=min(left, 0.02))  # type: ignore[attr-defined]
            monitor.poll()

    def out(name: str) -> Any:
        return None if logs is None else open(logs / f"{name}.log", "w")  # noqa: SIM115

    nodes = [NodeProcess(name, argv, out(name)) for name, argv in cmds]
    rec = NodeProcess("recorder", recorder, out("recorder")) if recorder else None
    failure = ""
    progress = Progress(last_step + 1, dt)
    restarts: dict[str, int] = {}
    try:
        if rec is not None:
            rec.start()
        for p in nodes:
            p.start()
        started = time.monotonic()
        limit = args.timeout if args.timeout else 30.0 + 20.0 * args.duration
        while not stop:
            spin(0.05)
            progress.update(monitor.last_step)
            failure = _respawn(nodes, rec, args.respawn, restarts)
            if failure:
                break
            if monitor.last_step >= last_step:
                spin(0.2)  # the last command, estimate and diagnostics
                break
            if monitor.first_wall is None:
                if time.monotonic() - started > START_TIMEOUT_S:
                    failure = f"the plant did not start within {START_TIMEOUT_S:g} s"
                    break
            elif time.monotonic() - monitor.first_wall > limit:
                failure = f"step {last_step} not reached within {limit:g} s"
                break
    except RunError as exc:
        failure = str(exc)
    finally:
        progress.done()
        # The plant first (nothing new enters the loop), then the rest of the loop: each
        # node waits for its readers to acknowledge everything before it exits; the
        # recorder last, once it has taken what every node counted as sent.
        stop_all(nodes[:1], GRACE_S, idle=spin)
        stop_all(nodes[1:], GRACE_S, idle=spin)
        recording = None
        if rec is not None:
            recording = _drain_recorder(monitor, spin)
            stop_all([rec], 2 * GRACE_S, idle=spin)
        for s, h in old.items():
            signal.signal(s, h)
        monitor.poll()
        summary = monitor.summary(values, last_step)
        executor.shutdown()  # type: ignore[attr-defined]
        monitor.close()
        rclpy.try_shutdown(context=context)
    bad = [p for p in nodes + ([rec] if rec else []) if p.returncode not in (0, None)]
    if bad and not failure:
        failure = ", ".join(f"{p.name} exited with {p.returncode}" for p in bad)
    rejoined = {name.rsplit("/", 1)[-1]: int(kv["joined_at_step"])
                for name, kv in monitor.diagnostics.items()
                if kv.get("joined_late", "0") != "0"}
    summary.update(mode="lockstep" if args.lockstep else "real time", compose=args.compose,
                   preset=args.preset, scenario=args.scenario, controller=args.controller,
                   nodes=_node_lines(monitor.diagnostics),
                   exit_codes={p.name: p.returncode for p in nodes + ([rec] if rec else [])},
                   restarts=restarts, rejoined_at_step=rejoined,
                   failure=failure or None, bag=args.bag, dt=dt, **args.dds.summary())
    if rejoined:
        # A node that restarted lost its state: the run completed but is not `msbs sim`'s.
        summary["note"] = ("restarted: " + ", ".join(f"{n} rejoined at step {k}"
                                                    for n, k in rejoined.items()))
    if recording is not None:
        summary["recording"] = recording
        _store_recording(Path(args.bag), recording)
        if recording["lost"] and not failure:
            failure = "the bag lost messages: " + ", ".join(
                f"{t} {n} of {recording['sent'][t]}" for t, n in recording["lost"].items())
    if summary.get("monitor_missed_states"):
        print(f"msbs run: the runner's monitor missed {summary['monitor_missed_states']} of "
              f"the plant's states; the metrics cover the {summary['steps']} it saw",
              file=sys.stderr)
    if rec is not None and provenance is not None:
        _stamp_bag(args, provenance)
    if args.json:
        print(json.dumps(summary))
    else:
        _print(summary)
    if stop and not failure:
        return 130
    if failure:
        print(f"msbs run: {failure}", file=sys.stderr)
        return 1
    return 0


def _stamp_bag(args: argparse.Namespace, params: dict[str, dict[str, Value]]) -> None:
    """Store every node's parameters and the msbs version in the bag (bag_meta)."""
    from msbs_bringup import bag, bag_meta

    what = choices.header(args.preset, args.scenario, args.controller, args.duration)
    try:
        bag_meta.stamp(args.bag, params, f"msbs run: {what}, "
                       + ("lockstep" if args.lockstep else "real time")
                       + f", --compose {args.compose}")
    except (bag.BagError, OSError) as exc:
        print(f"msbs run: {exc}", file=sys.stderr)


def _respawn(nodes: list[NodeProcess], rec: NodeProcess | None, respawn: bool,
             restarts: dict[str, int]) -> str:
    """A process that exited: with --respawn a loop process other than the plant's is
    started again (as launch's respawn does) and rejoins; otherwise the run fails."""
    for i, p in enumerate(nodes):
        if p.poll() is None:
            continue
        if not respawn or i == 0:
            return f"{p.name} exited with {p.returncode}"
        restarts[p.name] = restarts.get(p.name, 0) + 1
        print(f"msbs run: {p.name} exited with {p.returncode}; starting it again "
              f"(restart {restarts[p.name]})", file=sys.stderr)
        p.start()
    if rec is not None and rec.poll() is not None:
        return f"recorder exited with {rec.returncode}"
    return ""


def _drain_recorder(monitor: Monitor, spin: Any) -> dict[str, Any]:
    """Wait until the recorder has taken everything the stopped nodes sent (their final
    diagnostics count it), then say what was sent, recorded and lost, per topic."""
    sent: dict[str, int] = {}
    deadline = time.monotonic() + DRAIN_TIMEOUT_S
    while True:
        spin(0.05)
        sent = {}
        for kv in monitor.diagnostics.values():
            for key, value in kv.items():
                if key.startswith("sent:"):
                    sent[key[5:]] = sent.get(key[5:], 0) + int(value)
        taken = {k[6:]: n for k, n in monitor.board.reports.get("recorder", {}).items()
                 if k.startswith("taken:")}
        behind = {t: n - taken.get(t, 0) for t, n in sent.items() if n > taken.get(t, 0)}
        if not behind or time.monotonic() > deadline:
            break
    return {"sent": sent, "recorded": {t: taken.get(t, 0) for t in sent},
            "lost": behind}


def _store_recording(bag_dir: Path, recording: dict[str, Any]) -> None:
    """The sent/recorded/lost counts beside the bag (msbs-recording.json): a bag that
    lost messages says so to whoever opens it later (msbs report reads it)."""
    if bag_dir.is_dir():
        (bag_dir / RECORDING_FILE).write_text(json.dumps(recording, indent=1) + "\n")


def _print(s: dict[str, object]) -> None:
    def fmt(v: object) -> str:
        return f"{v:.3f}" if isinstance(v, float) else str(v)

    what = choices.header(str(s["preset"]), str(s["scenario"]), str(s["controller"]),
                          float(s["planned_steps"]) * float(s["dt"]))  # type: ignore[arg-type]
    print(f"{'ran':>24}: {what}, {s['mode']}")
    keys = ["steps", "planned_steps", "complete", "held_in_gap", "small_signal_stable",
            *metrics.KEYS, "sim_s", "wall_s", "steps_per_s"]
    if s["mode"] == "real time":
        keys += ["commands_in_time_pct", "safe_output_cycles"]
    keys += ["monitor_missed_states", "positions_sent", "positions_controlled",
             "position_rate_hz", "bag", "note", "ros_domain_id", "discovery_range"]
    for k in keys:
        note = ""
        if k in ("commands_in_time_pct", "safe_output_cycles") and s.get(k) is None:
            note = " (the node's final diagnostics did not arrive: not known)"
        print(f"{k:>24}: {fmt(s.get(k))}{note}")
    for name, kv in s["nodes"].items():  # type: ignore[attr-defined]
        print(f"{name:>24}: " + " ".join(f"{k}={v}" for k, v in kv.items()))
    rec = s.get("recording")
    if isinstance(rec, dict):
        print(f"{'recorded':>24}: " + " ".join(
            f"{t}={n}/{rec['sent'][t]}" for t, n in sorted(rec["recorded"].items())))
        if rec["lost"]:
            print(f"{'LOST':>24}: " + " ".join(f"{t}={n}" for t, n in rec["lost"].items()))
