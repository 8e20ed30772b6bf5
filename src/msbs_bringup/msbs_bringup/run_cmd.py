"""Run the ROS node graph, each process as `ros2 run` starts it (install/lib/<pkg>/<exe>
--ros-args -p name:=value ...; a composed group as `loop_container`), for a given time;
then stop the nodes (SIGINT, then SIGTERM/SIGKILL after a grace period), summarise the
run and judge it (msbs_report.verdict: exit 0 passed, 1 the runner failed, 2 refused, 3
the run failed its verdict, 130 interrupted).

Unless told (--compose, --set thread_priority=..., --set cpu_dma_latency=...) a real-time
run composes the loop in one process under the real-time settings where the machine
permits them, the layout measured to hold 2 kHz, and says so in one line
(msbs_bringup.run_defaults); a lockstep run keeps one process per node and normal
scheduling.

The plant stops stepping after --duration of simulated time; in real time that takes
about --duration of wall time, in lockstep as long as the machine needs. The runner
watches the graph with its own subscriber (every plant state, every CCD sample, the
estimates and the nodes' /diagnostics) and computes the same metrics as `msbs sim`.

The graph runs on a DDS domain of its own, claimed for the run (so two runs on one
machine never see each other), with discovery on localhost, unless ROS_DOMAIN_ID or
ROS_AUTOMATIC_DISCOVERY_RANGE is set; the domain is printed (docs/graph.md, "Across hosts").

On a rig (--rig HOST:PORT, docs/bridge.md) the hardware bridge stands in for the plant and
the CCD; the rest of the graph is the same. The rig (or `rig_emulator`) sets the load and
runs for as long as it runs: the runner stops after --duration of the rig's steps.
"""

from __future__ import annotations

import argparse
import math
import socket
import sys
from collections.abc import Mapping
from pathlib import Path

from msbs.control.params import CONTROLLER_MODES
from msbs.loop.simulator import ALL_PARAMS, check_duration, settings
from msbs.params import ParamError, Value, parse_assignment
from msbs.plant.disturbance import SCENARIOS
from msbs.plant.model import PlantSettings
from msbs_bringup import case_options, domain, params_file, run_defaults, sim_dof6
from msbs_bringup.live_params import LIVE_PARAMS

# loop_container and bench/ import these two from here.
from msbs_bringup.node_registry import LAYOUTS, MONITOR, NODES, node_classes  # noqa: F401
from msbs_bringup.processes import RunError, executable
from msbs_report import choices
from msbs_report.verdict import EXIT_REFUSED, VERDICT_PARAMS

__all__ = [
    "EPILOG",
    "HELP",
    "add_arguments",
    "check_arguments",
    "choose_defaults",
    "rig_address",
    "run",
    "split_overrides",
]

HELP = "run the ROS node graph (real time or lockstep) and judge the run"
EPILOG = choices.epilog(SCENARIOS, CONTROLLER_MODES)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of `msbs run`."""
    case_options.add_case_arguments(
        p,
        CONTROLLER_MODES,
        controller_help="estimator and compensation (below)",
        duration=5.0,
        set_help="any model or node parameter (repeatable)",
    )
    params_file.unset_defaults(p)  # a --params-file may set what was not given
    sim_dof6.add_dof_argument(p)  # --dof {1,6}; the 6-DOF graph is run_dof6's
    _add_graph_options(p)
    _add_output_options(p)
    _add_process_options(p)


def _add_graph_options(p: argparse.ArgumentParser) -> None:
    """--params-file, --lockstep, --compose, --late-limit, --executor: the graph and how it
    is judged."""
    p.add_argument(
        "--params-file",
        metavar="YAML",
        help="the nodes' parameters from a ROS 2 parameter file (/** and per-node sections, "
        "as --write-params writes it), checked before anything starts; --set and the "
        "options given win over it (docs/params-file.md)",
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="deterministic: the plant waits for each command (sim time)",
    )
    p.add_argument(
        "--compose",
        choices=tuple(LAYOUTS),
        help="none: one process per node (as ros2 run); pairs: plant+CCD and "
        "estimator+controller, two processes; all: the loop in one process. Default: "
        "chosen to hold 2 kHz, said in one line (real time: all, pairs with --respawn, "
        "with thread_priority=80 cpu_dma_latency=0 where permitted; lockstep: none)",
    )
    limit = VERDICT_PARAMS["late_commands_limit"]
    p.add_argument(
        "--late-limit",
        type=float,
        default=limit.default,
        metavar="PCT",
        help="real time: the run fails its verdict (exit 3) when more than PCT %% of its "
        f"commands missed their period (default: {limit.default:g}; 100: never on lateness)",
    )
    p.add_argument(
        "--executor",
        choices=("events", "single"),
        default="events",
        help="executor of every node (single: SingleThreadedExecutor)",
    )


def _add_output_options(p: argparse.ArgumentParser) -> None:
    """--bag, --storage, --live, --timeout, --quiet, --dry-run, --write-params, --json:
    what the run leaves and prints."""
    p.add_argument("--bag", metavar="DIR", help="record every /msbs topic to this bag")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), help="bag storage")
    p.add_argument(
        "--live",
        nargs="?",
        type=int,
        const=LIVE_PARAMS["port"].default,
        metavar="PORT",
        help="live plots: also start the live_view node, serving the loop's topics to "
        f"Foxglove on ws://127.0.0.1:PORT (default {LIVE_PARAMS['port'].default}; "
        "docs/live-view.md)",
    )
    p.add_argument(
        "--timeout",
        type=float,
        help="wall seconds (> 0) after step 0 before giving up (default: 30 + 20 x duration)",
    )
    p.add_argument(
        "--quiet",
        action="store_true",
        help="node logs to log/msbs-run/<node>.log (the path is printed)",
    )
    p.add_argument("--dry-run", action="store_true", help="print the commands and exit")
    p.add_argument(
        "--write-params",
        metavar="YAML",
        help="write every node's parameters for these settings (and --params-file) as a "
        "ros2 parameter file, each with its unit and range, and exit",
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def _add_process_options(p: argparse.ArgumentParser) -> None:
    """--respawn, --rig: which processes run and what happens when one exits."""
    p.add_argument(
        "--respawn",
        action="store_true",
        help="start a loop process that exits again (not the plant's), as "
        "launch's respawn=True; it rejoins the run (lockstep: the summary "
        "says where, and the run no longer equals msbs sim)",
    )
    p.add_argument(
        "--rig",
        metavar="HOST:PORT",
        help="run on the rig (or rig_emulator) at HOST:PORT: hardware_bridge "
        "instead of plant_sim and ccd_sensor; its other parameters with "
        "--set (key_file=PATH, bind_port=..., docs/bridge.md)",
    )


def split_overrides(args: argparse.Namespace) -> tuple[dict[str, object], dict[str, object]]:
    """(model overrides for settings(), node-only parameters)."""
    model: dict[str, object] = {}
    extra: dict[str, object] = {"lockstep": bool(args.lockstep), "executor": args.executor}
    if args.rig:
        # The rig steps for as long as it runs; the runner stops after --duration.
        extra["rig_address"], extra["rig_port"] = rig_address(args.rig)
    else:
        extra["duration"] = args.duration
    for text in args.set:
        name, value = parse_assignment(text)
        (model if name in ALL_PARAMS else extra)[name] = value
    if args.seed is not None:
        model.setdefault("sensor_seed", args.seed)
        model.setdefault("disturbance_seed", args.seed)
    return model, extra


def rig_address(text: str) -> tuple[str, int]:
    """--rig HOST:PORT as (host, port), or ParamError naming what is wrong."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ParamError(
            f"--rig {text!r}: expected HOST:PORT, a host name or IPv4 address "
            "and a UDP port 1-65535 (e.g. 127.0.0.1:47100)"
        )
    return host, int(port)


def check_arguments(args: argparse.Namespace, values: dict[str, object]) -> None:
    """Refuse, with ParamError naming the option, a --duration, --timeout, --late-limit
    or --write-params that the run could not use (before anything starts)."""
    check_duration(args.duration, PlantSettings.from_values(values).control_period)
    try:
        VERDICT_PARAMS["late_commands_limit"].check(args.late_limit)
    except ParamError:
        raise ParamError(
            f"--late-limit {args.late_limit:g}: must be a share of the commands, 0-100 %"
        ) from None
    if args.timeout is not None and not (args.timeout > 0 and math.isfinite(args.timeout)):
        raise ParamError(f"--timeout {args.timeout:g}: must be a positive number of wall seconds")
    if args.write_params:
        path = Path(args.write_params)
        if path.is_dir():
            raise ParamError(f"--write-params {path}: is a directory; give a file name")
        if not path.parent.is_dir():
            raise ParamError(f"--write-params {path}: its folder {path.parent} does not exist")


def choose_defaults(
    args: argparse.Namespace, from_file: Mapping[str, object] | None = None
) -> run_defaults.Choice:
    """The layout and scheduling of this run (msbs_bringup.run_defaults): what the user
    gave (--set, or the params file's values `from_file`), the rest chosen to hold 2 kHz
    on this machine (probed only when needed)."""
    given = {k: str(v) for k, v in (from_file or {}).items()}
    given.update(parse_assignment(text) for text in args.set)
    real_time = not args.lockstep
    return run_defaults.choose(
        lockstep=bool(args.lockstep),
        respawn=bool(args.respawn),
        compose=args.compose,
        given=given,
        cpus=run_defaults.cpu_count(),
        fifo_refused=run_defaults.probe_fifo() if real_time else None,
        latency_refused=run_defaults.probe_latency()
        if real_time and "cpu_dma_latency" not in given
        else None,
    )


def run(args: argparse.Namespace) -> int:
    """Run the graph (or write its parameters, or print its commands); the exit code."""
    # These load rclpy and every node module: imported when the command runs, not when
    # `msbs --help` builds its parser.
    from msbs_bringup.node_params import commands, node_parameters
    from msbs_bringup.run_graph import run_graph

    params_file.settle(args)
    if getattr(args, "dof", 1) == 6:
        from msbs_bringup import run_dof6  # loads rclpy, as the one-axis run does

        return run_dof6.run(args)
    rig = bool(args.rig)
    model, extra = split_overrides(args)
    # The file's values where the command line left them; per_node: one node's alone.
    per_node, from_file = (
        params_file.apply_to_run(args, model, extra, rig) if args.params_file else ({}, {})
    )
    values = settings(args.preset, args.scenario, args.controller, model)
    if args.params_file:
        params_file.name_case(args, values)
    check_arguments(args, values)
    # Step 0 waits for the runner's monitor, the balance and the recorder (msbs.topics).
    extra["wait_for"] = MONITOR + ",balance" + (",recorder" if args.bag else "")
    keep = {parse_assignment(text)[0] for text in args.set} | set(from_file)
    if args.write_params:
        return _write_params(args, values, extra, per_node, keep, from_file)
    _take_choice(args, extra, from_file)
    if rig and "autostart" not in keep:
        # The runner drives the bridge's lifecycle (run_graph, lifecycle_client); a
        # --write-params file keeps the node's default, for ros2 run and launch.
        extra["autostart"] = False
    params = node_parameters(values, extra, rig=rig, keep=keep, per_node=per_node)
    try:
        cmds = commands(params, args.compose, rig)
        recorder = None
        if args.bag:
            recorder = _recorder_argv(args)
        if args.live is not None:  # not in the loop: stopped with it, never waited for
            cmds.append(("live_view", _live_argv(args)))
    except RunError as exc:
        print(f"msbs run: {exc}", file=sys.stderr)
        return EXIT_REFUSED
    if args.dry_run:
        for _name, argv in ([("recorder", recorder)] if recorder else []) + cmds:
            print(" ".join(argv))
        return 0
    # What the bag will say produced it: every node's parameters as it starts.
    provenance = (
        node_parameters(values, extra, full=True, rig=rig, keep=keep, per_node=per_node)
        if recorder
        else None
    )
    # The graph's own DDS domain (or the user's ROS_DOMAIN_ID), exported before the
    # runner's context and the node processes exist; held until this process exits.
    args.dds = domain.claim()
    args.dds.apply()
    print(f"msbs run: DDS domain {args.dds.describe()}", file=sys.stderr)
    with args.dds:
        return run_graph(args, values, cmds, recorder, provenance)


def _write_params(
    args: argparse.Namespace,
    values: dict[str, object],
    extra: Mapping[str, object],
    per_node: Mapping[str, Mapping[str, Value]],
    keep: set[str],
    from_file: Mapping[str, object],
) -> int:
    """--write-params: every node's parameters as given, as a ros2 parameter file; the
    runner's choice of layout and scheduling is the runner's, not a node's default, so
    those left to it are comments saying what it picks."""
    from msbs_bringup.node_params import node_parameters
    from msbs_bringup.node_registry import node_tables

    rig = bool(args.rig)
    full = node_parameters(
        values,
        {k: v for k, v in extra.items() if k not in ("wait_for", "duration")},
        full=True,
        rig=rig,
        per_node=per_node,
    )
    unset = _scheduling_notes(args, keep, from_file)
    title = (
        f"msbs parameters: preset {args.preset}, scenario {args.scenario}, "
        f"controller {args.controller}"
        + (", lockstep" if args.lockstep else "")
        + (f", rig {args.rig}" if rig else "")
    )
    params_file.write(args.write_params, full, title, node_tables(rig), unset)
    return 0


def _take_choice(
    args: argparse.Namespace, extra: dict[str, object], from_file: Mapping[str, object]
) -> None:
    """The layout and scheduling chosen for this run (choose_defaults) into `args`
    (compose, support_priority, chosen: for the summary) and the nodes' `extra`
    parameters, and its one line on stderr."""
    choice = choose_defaults(args, from_file)
    args.compose = choice.compose
    extra.update(choice.settings)
    args.support_priority = choice.support_priority
    args.chosen = {
        "compose": choice.compose,
        "settings": choice.settings,
        "support_priority": choice.support_priority,
        "why": choice.line,
    }
    print(choice.line, file=sys.stderr)


def _scheduling_notes(
    args: argparse.Namespace, keep: set[str], from_file: Mapping[str, object]
) -> dict[str, str]:
    """--write-params: the scheduling parameters left to msbs run's own choice (not
    given), written as comments that say what it picks, so the file does not fix them."""
    if args.lockstep:  # a lockstep node takes these only when given (process.py)
        return {
            n: "lockstep takes it only when given" for n in run_defaults.SCHEDULING if n not in keep
        }
    picked = choose_defaults(args, from_file).settings
    return {
        n: f"not given, msbs run picks {picked[n]} on this machine"
        if n in picked
        else "not given, msbs run leaves it here (the machine refuses it)"
        for n in run_defaults.SCHEDULING
        if n not in keep
    }


def _recorder_argv(args: argparse.Namespace) -> list[str]:
    bag = Path(args.bag)
    if bag.exists():
        raise RunError(f"--bag {bag}: exists already; choose a new directory")
    if not bag.parent.is_dir():
        raise RunError(f"--bag {bag}: its parent directory {bag.parent} does not exist")
    argv = [
        str(executable("msbs_bringup", "recorder")),
        "--ros-args",
        "-p",
        f"output:={bag}",
        "-p",
        "discovery_period:=0.2",
    ]
    if args.storage:
        argv += ["-p", f"storage:={args.storage}"]
    if args.lockstep:
        argv += ["-p", "use_sim_time:=true"]
    return argv


def _live_argv(args: argparse.Namespace, dof: int = 1) -> list[str]:
    """The live view's command (msbs_bringup.live_view_node) on port --live, serving the
    loop of `dof` (6: the 6-DOF graph's, run_dof6); a port that is not free is refused
    (RunError) before anything starts, unless --dry-run."""
    port = int(args.live)
    if not 1 <= port <= 65535:
        raise RunError(f"--live {port}: expected a TCP port 1-65535")
    if not args.dry_run:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as a server binds
            try:
                s.bind(("127.0.0.1", port))
            except OSError as exc:
                raise RunError(
                    f"--live {port}: the port is taken ({exc.strerror}: another live view "
                    "or Foxglove bridge?); give another, e.g. --live 8766"
                ) from None
        print(
            f"msbs run: live view on ws://127.0.0.1:{port} (Foxglove: Open connection, "
            "Foxglove WebSocket; "
            + (
                "layout docs/foxglove/msbs-live-layout.json)"
                if dof == 1
                else "layout docs/foxglove/msbs-live-6dof-layout.json)"
            ),
            file=sys.stderr,
        )
    argv = [str(executable("msbs_bringup", "live_view")), "--ros-args", "-p", f"port:={port}"]
    return argv + (["-p", f"dof:={dof}"] if dof != 1 else [])
