"""`rig_emulator`: the command line of the emulated rig (emulator.py, faults.py).

    rig_emulator --preset paper-sim --scenario square --mode lockstep --duration 3
    rig_emulator --inject --corrupt 0.05      # new fault settings for a running emulator
    rig_emulator --make-key                   # once: the pre-shared key, mode 0600

SIGINT/SIGTERM stop it (it prints its counters and the round trip), SIGUSR1 presses the
rig's own e-stop and SIGUSR2 releases it (docs/bridge.md, "E-stop chain").
`--command-hold S --safe-ramp S` set its realtime command watchdog, the plant side's
(msbs.runtime.coil_guard): a late command held, then ramped to 0 V and latched.
`--host-gone S` (default 3 s): a host silent this long, with the coil at 0 V, has left: the
emulator says so and idles, powered with the coil latched at 0 V, without stepping the
model, until a host's HELLO (or command) comes; it keeps waiting (a rig stays up for the
next host), so `--duration` counts only the plant time it stepped and SIGINT stops it.
`--thread-priority 80 --cpu-dma-latency 0` run it as a rig's I/O computer runs: SCHED_FIFO
and shallow CPU idle states (msbs.runtime.realtime; a refusal is a warning), `--stats FILE`
writes its counters and round trip as JSON when it stops.

    rig_emulator --dof 6 --scenario liftoff --wait-for-host --port 0 --stats s.json

`--dof 6` runs the ten-coil rig of protocol version 4 (emulator_dof6.RigEmulator6, the
offline 6-DOF loop's plant side from the same values as `msbs sim --dof 6`) with the same
options, less what it does not have yet (--inject, faults on what it receives,
--round-trip-from, --host-gone: refused by name); its faults apply to what it sends, and
its `--stats` has the rate, the CPU per step, the faults and whether the rod was held.
`--wait-for-host` steps nothing until a host's first command is in: SAMPLE 0 is offered
every period meanwhile, in the configured mode (emulator_base `run`). In hover the 6-DOF
rod has no support under it and falls out of the gap at 0 V in a few tens of
ms; `--scenario liftoff` starts it on its support, as a rig starts.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import signal
import socket
import sys
import threading
import time
from dataclasses import replace
from typing import Any

from msbs.params import DEFAULT_PRESET, PRESETS, ParamError, parse_assignment
from msbs.plant.disturbance import SCENARIOS
from msbs.runtime import realtime
from msbs.runtime.coil_guard import GUARD_PARAMS
from msbs.sixdof.simulator import SIXDOF_OFFLINE_SCENARIOS, SIXDOF_PARAMS_ALL, SIXDOF_SCENARIOS
from msbs_rig import protocol as rp
from msbs_rig import udp
from msbs_rig.emulator import HOST_GONE_RANGE, MODES, TABLE, EmulatorConfig, RigEmulator
from msbs_rig.emulator_base import EmulatorBase
from msbs_rig.emulator_dof6 import Emulator6Config, RigEmulator6
from msbs_rig.faults import DIRECTIONS, FaultConfig
from msbs_rig.protocol import DEFAULT_HOST_PORT, DEFAULT_RIG_PORT

__all__ = ["build_parser", "config6_from_args", "config_from_args", "main", "send_fault"]

FAULT_PROBABILITIES = ("drop", "duplicate", "reorder", "corrupt", "truncate", "oversize")
# What RigEmulator6 does not have yet (emulator_dof6's docstring): refused with --dof 6
# when given, by option, rather than silently not done.
# The 6-DOF rig's scenarios: the hover ones and the lift-off from the support (the rod
# rests on it at 0 V, so a host's start-up costs it nothing: what a rig does).
SCENARIOS6 = (*SIXDOF_SCENARIOS, *SIXDOF_OFFLINE_SCENARIOS)
_NOT_DOF6 = (
    "inject",
    "round_trip_from",
    "host_gone",
)


def build_parser() -> argparse.ArgumentParser:
    """The `rig_emulator` argument parser (one-axis and, with --dof 6, the 6-DOF rig)."""
    ap = argparse.ArgumentParser(
        prog="rig_emulator",
        description="Emulated MSBS rig: the rig side of the UDP protocol (docs/rig-protocol.md) on "
        "the core plant model. Prints one line per state change.",
    )
    _add_model(ap)
    _add_timing(ap)
    _add_faults(ap.add_argument_group("fault injection (also at run time with --inject)"))
    _add_key(ap.add_argument_group('key (docs/rig-protocol.md, "The key")'))
    return ap


def _add_model(ap: argparse.ArgumentParser) -> None:
    """--dof, --preset, --scenario, --set and the sockets."""
    ap.add_argument(
        "--dof",
        type=int,
        choices=(1, 6),
        default=1,
        help="1: the x-axis rig (protocol version 3); 6: the ten-coil 6-DOF rig (version 4, "
        "RigEmulator6: faults on what it sends only, no --inject or --host-gone yet)",
    )
    ap.add_argument("--preset", default=DEFAULT_PRESET, choices=PRESETS, help="parameter preset")
    ap.add_argument(
        "--scenario",
        choices=[*SCENARIOS, *(s for s in SCENARIOS6 if s not in SCENARIOS)],
        help=f"disturbance scenario (--dof 6: {', '.join(SCENARIOS6)}; default hover)",
    )
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a plant, sensor or disturbance parameter (repeatable)",
    )
    ap.add_argument("--bind", default="127.0.0.1", help="address to listen on (default loopback)")
    ap.add_argument("--port", type=int, default=DEFAULT_RIG_PORT, help="UDP port to listen on")
    ap.add_argument("--host-address", default="127.0.0.1", help="where the host (bridge) listens")
    ap.add_argument("--host-port", type=int, default=DEFAULT_HOST_PORT)


def _add_timing(ap: argparse.ArgumentParser) -> None:
    """--mode, the watchdog, --duration, --wait-for-host, --stats and the scheduling."""
    ap.add_argument("--mode", choices=MODES, default="realtime")
    hold, ramp = GUARD_PARAMS["command_hold"], GUARD_PARAMS["safe_ramp"]
    ap.add_argument(
        "--command-hold",
        type=float,
        default=hold.default,
        metavar="S",
        help="realtime command watchdog: a late command is held at most S s, then ramped "
        f"to 0 V over --safe-ramp and latched until the host re-arms (default {hold.default}"
        f", {hold.range_text()})",
    )
    ap.add_argument(
        "--safe-ramp",
        type=float,
        default=ramp.default,
        metavar="S",
        help=f"the watchdog's ramp to 0 V [s] (default {ramp.default}, {ramp.range_text()})",
    )
    ap.add_argument("--lockstep-timeout", type=float, default=0.1, help="[s] wall clock")
    ap.add_argument(
        "--host-gone",
        type=float,
        default=EmulatorConfig.host_gone,
        metavar="S",
        help="a host silent S s (wall clock) with the coil at 0 V has left: say so and idle, "
        "the coil latched at 0 V and the model not stepped, until a host is heard again "
        f"(default {EmulatorConfig.host_gone:g}, range [{HOST_GONE_RANGE[0]:g}, "
        f"{HOST_GONE_RANGE[1]:g}])",
    )
    ap.add_argument("--duration", type=float, help="run for this much plant time [s], then exit")
    ap.add_argument(
        "--wait-for-host",
        action="store_true",
        help="step the model only once a host's first command is in (a rod "
        "with no support under it falls out of the gap at 0 V before a host is up)",
    )
    ap.add_argument(
        "--stats",
        metavar="PATH",
        help="write the counters and the round trip (JSON) here when it stops",
    )
    ap.add_argument(
        "--round-trip-from",
        type=float,
        default=0.0,
        metavar="T",
        help="time the round trip of the samples from T s of plant time on (leave a warm-up out)",
    )
    ap.add_argument(
        "--thread-priority",
        type=int,
        default=0,
        metavar="P",
        help="SCHED_FIFO priority 1-99 for the rig loop (0: normal scheduling)",
    )
    ap.add_argument(
        "--cpu-dma-latency",
        type=int,
        default=-1,
        metavar="US",
        help="hold /dev/cpu_dma_latency at US while running (-1: do not)",
    )


def _add_faults(g: argparse._ArgumentGroup) -> None:
    """The fault injection's options (FaultConfig; --inject)."""
    for name in FAULT_PROBABILITIES:
        g.add_argument(
            f"--{name}",
            type=float,
            default=0.0,
            metavar="P",
            help=f"probability to {name} a datagram",
        )
    g.add_argument("--delay", type=float, default=0.0, metavar="MS", help="delay every datagram")
    g.add_argument("--silence", type=float, default=0.0, metavar="S", help="send nothing for S s")
    g.add_argument(
        "--silence-at",
        type=float,
        default=0.0,
        metavar="T",
        help="start the silence T s after start (with --inject: on arrival)",
    )
    g.add_argument("--fault-seed", type=int, default=1)
    g.add_argument(
        "--fault-direction",
        choices=list(DIRECTIONS),
        default="tx",
        help="tx: what the rig sends, rx: what it receives",
    )
    g.add_argument(
        "--inject",
        action="store_true",
        help="send these fault settings to the emulator at --bind:--port and exit "
        "(it takes them from a loopback address only, tagged with the key)",
    )


def _add_key(k: argparse._ArgumentGroup) -> None:
    """--key-file and --make-key."""
    k.add_argument(
        "--key-file",
        default="",
        metavar="PATH",
        help=f"the pre-shared rig key (default {rp.DEFAULT_KEY_FILE}); the bridge's "
        "key_file must be the same key",
    )
    k.add_argument(
        "--make-key",
        metavar="PATH",
        nargs="?",
        const="",
        help=f"write a new random key to PATH (default {rp.DEFAULT_KEY_FILE}), "
        "mode 0600, and exit; never overwrites",
    )


def config_from_args(args: argparse.Namespace) -> EmulatorConfig:
    """The EmulatorConfig the parsed arguments ask for, checked (ParamError or ValueError
    naming what is wrong)."""
    if args.scenario is not None and args.scenario not in SCENARIOS:
        raise ParamError(
            f"--scenario {args.scenario}: a 6-DOF scenario; the x-axis rig's are "
            f"{', '.join(SCENARIOS)} (or give --dof 6)"
        )
    overrides: dict[str, object] = {}
    for text in args.set:
        name, value = parse_assignment(text)
        TABLE[name]  # unknown names fail here with the list of known ones
        overrides[name] = value
    cfg = EmulatorConfig(
        preset=args.preset,
        scenario=args.scenario,
        overrides=overrides,
        **_link_fields(args),
        host_gone=args.host_gone,
        faults=_faults(args),
        silence_at=args.silence_at,
        round_trip_from=args.round_trip_from,
    )
    cfg.check()
    cfg.params()
    _check_run(args)
    return cfg


def _faults(args: argparse.Namespace) -> FaultConfig:
    """The fault injection's settings of the command line (ValueError naming a bad one)."""
    return FaultConfig(
        args.drop,
        args.duplicate,
        args.reorder,
        args.corrupt,
        args.truncate,
        args.oversize,
        args.delay,
        args.silence,
        args.fault_seed,
        DIRECTIONS[args.fault_direction],
    )


def _link_fields(args: argparse.Namespace) -> dict[str, Any]:
    """What both rigs' configs take from the command line alike: the socket, the host's
    address, the timing mode, the coil guard's hold and ramp, and the key."""
    return {
        "bind": args.bind,
        "port": args.port,
        "host_address": args.host_address,
        "host_port": args.host_port,
        "mode": args.mode,
        "command_hold": args.command_hold,
        "safe_ramp": args.safe_ramp,
        "lockstep_timeout": args.lockstep_timeout,
        "key_file": args.key_file,
    }


def config6_from_args(args: argparse.Namespace) -> Emulator6Config:
    """The Emulator6Config of `rig_emulator --dof 6`, checked: a 6-DOF scenario, --set
    names of the 6-DOF model's tables, and none of what RigEmulator6 lacks (_NOT_DOF6),
    each refused by its option (ParamError or ValueError)."""
    defaults = build_parser().parse_args([])
    given = [n for n in _NOT_DOF6 if getattr(args, n) != getattr(defaults, n)]
    if given:
        options = ", ".join("--" + n.replace("_", "-") for n in given)
        raise ParamError(f"{options}: not offered with --dof 6 yet (the x-axis rig has it)")
    scenario = args.scenario or "hover"
    if scenario not in SCENARIOS6:
        raise ParamError(f"--scenario {scenario}: with --dof 6 allowed {', '.join(SCENARIOS6)}")
    overrides: dict[str, object] = {}
    for text in args.set:
        name, value = parse_assignment(text)
        if name not in SIXDOF_PARAMS_ALL:
            raise ParamError(f"--set {name}: not a parameter of the 6-DOF model")
        overrides[name] = value
    cfg = Emulator6Config(
        preset=args.preset,
        scenario=scenario,
        overrides=overrides,
        **_link_fields(args),
        faults=_faults(args),
        silence_at=args.silence_at,
    )
    cfg.check()
    cfg.values()  # the model's values: a bad --set value fails here, naming it
    _check_run(args)
    return cfg


def _check_run(args: argparse.Namespace) -> None:
    """ValueError naming a --duration, --thread-priority or --cpu-dma-latency out of range."""
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ValueError(f"duration={args.duration!r} must be a positive number of seconds")
    if not 0 <= args.thread_priority <= realtime.PRIORITY_MAX:
        raise ValueError(
            f"thread-priority={args.thread_priority!r} is out of range: allowed "
            f"0 (normal scheduling) or 1..{realtime.PRIORITY_MAX}"
        )
    if args.cpu_dma_latency < -1:
        raise ValueError(
            f"cpu-dma-latency={args.cpu_dma_latency!r} is out of range: allowed "
            "-1 (do not hold) or >= 0 us"
        )


def send_fault(cfg: FaultConfig, address: str, port: int, keys: rp.Keys) -> bytes:
    """Send `cfg` as a FAULT to the emulator at address:port, tagged with `keys` and
    stamped with the wall clock (the emulator refuses old or repeated stamps)."""
    data = rp.encode(cfg.to_message(0, time.time_ns()), keys)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(data, udp.resolve(address, port))
    return data


def main(argv: list[str] | None = None) -> int:
    """Run `rig_emulator` (or --inject, --make-key); the exit code."""
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        cfg: EmulatorConfig | Emulator6Config = (
            config6_from_args(args) if args.dof == 6 else config_from_args(args)
        )
    except (ParamError, ValueError) as e:
        ap.error(str(e))
    if args.make_key is not None:
        try:
            path = rp.make_key(args.make_key)
        except (rp.KeyFileError, OSError) as e:
            print(f"rig_emulator: {e}", file=sys.stderr)
            return 1
        print(
            f"wrote a new rig key to {path} (mode 0600); give the bridge the same file: "
            f"-p key_file:={path}"
        )
        return 0
    try:
        key = rp.load_key(args.key_file)
    except rp.KeyFileError as e:
        print(f"rig_emulator: {e}", file=sys.stderr)
        return 2
    cfg = replace(cfg, key=key)
    if isinstance(cfg, EmulatorConfig) and args.inject:
        send_fault(cfg.faults, args.bind, args.port, rp.Keys(key))
        print(f"sent FAULT to {args.bind}:{args.port}: {cfg.faults.describe()}")
        return 0
    return _serve(args, cfg)


def _serve(args: argparse.Namespace, cfg: EmulatorConfig | Emulator6Config) -> int:
    """Run the emulated rig of `cfg` until --duration or a signal (module docstring)."""
    emu: EmulatorBase | None = None
    stop_early = threading.Event()

    def on_signal(*_: object) -> None:
        stop_early.set()
        if emu is not None:
            emu.stop()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    # The rig's own e-stop button: SIGUSR1 presses it, SIGUSR2 releases it.
    signal.signal(signal.SIGUSR1, lambda *_: emu.press_estop() if emu else None)
    signal.signal(signal.SIGUSR2, lambda *_: emu.release_estop() if emu else None)
    try:
        emu = RigEmulator6(cfg) if isinstance(cfg, Emulator6Config) else RigEmulator(cfg)
    except OSError as e:
        print(f"rig_emulator: cannot bind {args.bind}:{args.port}: {e.strerror}", file=sys.stderr)
        return 1
    _realtime(args.thread_priority, args.cpu_dma_latency)
    # Everything built so far (the model's tables, numpy, the codec) lives as long as the
    # process: out of the collector's sight, as in the loop nodes' process
    # (msbs_graph.process). A full collection walked it all: 5 ms, ten 2 kHz periods.
    gc.freeze()
    try:
        if args.wait_for_host:
            _say_waiting(emu)
        if not stop_early.is_set():
            emu.run(args.duration, wait_for_host=args.wait_for_host)
    finally:
        emu.close()
        if args.stats and isinstance(emu, (RigEmulator, RigEmulator6)):
            with open(args.stats, "w") as f:
                json.dump(
                    {"scheduling": " ".join(map(str, realtime.scheduling())), **emu.stats()},
                    f,
                    indent=1,
                )
    return 0


def _say_waiting(emu: EmulatorBase) -> None:
    """--wait-for-host: say where the rig listens; `run(wait_for_host=True)` then holds the
    model at step 0, SAMPLE 0 offered every period in the configured mode (the HELLO
    says that mode), until the host's first command answers it (emulator_base)."""
    me = emu.address
    print(
        f"[{emu.TAG}] listening on {me[0]}:{me[1]}, waiting for a host's first command "
        "before the first period",
        flush=True,
    )


def _realtime(priority: int, latency_us: int) -> None:
    """SCHED_FIFO and the CPU idle latency as asked; a refusal is a warning on stderr
    (the emulator then runs with normal scheduling, as a loop node does)."""
    if latency_us >= 0:
        why = realtime.hold_cpu_latency(latency_us)
        if why:
            print(f"rig_emulator: warning: {why}", file=sys.stderr)
    if priority:
        why = realtime.set_fifo_priority(priority)
        if why:
            print(f"rig_emulator: warning: {why}: running with normal scheduling", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
