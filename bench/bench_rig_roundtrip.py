"""Round trip of the rig path at 2 kHz: rig -> hardware_bridge -> estimator + controller -> rig.

`rig_emulator` runs in real time in a process of its own, as the rig's I/O computer
would, and times each SAMPLE k from the moment it leaves to the arrival of the first
COMMAND answering k (msbs_rig.emulator, "Round trip"); the host side runs as
`loop_container --nodes hardware_bridge,disturbance_estimator,controller` (composed, the
layout `msbs run --rig ... --compose all` starts), as bridge + controller with the
estimator in a process of its own (split), or as one process per node. Each row
runs with its scheduling: `rt` = thread_priority 80 and cpu_dma_latency 0 on every host
process and on the emulator (refusals are printed), `normal` = neither.

Before each row the machine's floor is measured with the same scheduling (the empty 2 kHz
loop of bench_wakeup.py, in a process of its own), so each row has the floor of the same
minutes beside it: printed are the round trip's p50 / p99 / p99.9, the share of samples
not answered within one control period (late or never) and its ratio to the floor's share
of wakes more than 250 us late, and p99 against the floor's p99. Writes
bench/results/bench_rig_roundtrip.json. The machine is shared: quote the load with the
numbers (printed per row), and only ratios carry over from one day to another.

    scripts/in-env python bench/bench_rig_roundtrip.py [--seconds 8] [--rows composed-rt,...]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_wakeup import LATE_US, floor_of, ratio_to_floor, segment
from common import isolated_env, write

from msbs_bringup.container import RIG_SPLIT
from msbs_bringup.node_registry import graph_layout, graph_nodes, member

SCHEDULING = {"rt": (80, 0), "normal": (0, -1)}  # thread_priority, cpu_dma_latency


def _loop_only(groups: tuple[tuple[str, ...], ...]) -> tuple[tuple[str, ...], ...]:
    """The processes of a layout without the balance (not on the rig path)."""
    return tuple(g for g in groups if g != ("balance",))


def _rig_members(compose: str) -> tuple[tuple[str, ...], ...]:
    """`msbs run --rig --compose <compose>`'s processes, in loop_container --nodes names."""
    rows = {row[2]: row for row in graph_nodes(rig=True)}
    return tuple(tuple(member(rows[n]) for n in g) for g in graph_layout(compose, rig=True))


# The host processes (--nodes names of msbs_bringup.container per process): `msbs run
# --rig --compose all` and `none`, and RIG_SPLIT (the estimator in a process of its own,
# off the executor the round trip runs on).
HOST_LAYOUTS = {
    "composed": _loop_only(_rig_members("all")),
    "split": _loop_only(RIG_SPLIT),
    "processes": _loop_only(_rig_members("none")),
}
# make bench runs these two (its 5-minute budget); --rows adds processes-rt, composed-normal.
DEFAULT_ROWS = ("composed-rt", "split-rt")
WARMUP_S = 1.0  # plant time before the round trips are timed
START_TIMEOUT_S = 90.0


def floor_segment(priority: int, latency: int, seconds: float) -> dict[str, object]:
    """bench_wakeup's floor segment (the empty 2 kHz loop in a fresh process with this
    scheduling), summarised, and the load after it."""
    return {**floor_of([segment(priority, latency, seconds)]), "load_1min": os.getloadavg()[0]}


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def host_commands(
    groups: tuple[tuple[str, ...], ...], params: dict[str, object]
) -> list[tuple[str, list[str]]]:
    """(name, argv) per host process: a member alone by its executable, several in
    loop_container; each gets the parameters its node classes declare."""
    from msbs_bringup.container import MEMBERS, member_classes
    from msbs_bringup.processes import executable
    from msbs_graph.parameters import ros_value

    classes = member_classes()
    out = []
    for group in groups:
        if len(group) == 1:
            pkg, exe = MEMBERS[group[0]][:2]
            argv = [str(executable(pkg, exe)), "--ros-args"]
        else:
            argv = [
                str(executable("msbs_bringup", "loop_container")),
                "--nodes",
                ",".join(group),
                "--ros-args",
            ]
        names = {n for m in group for n in classes[m].TABLE.names()} | {"preset"}
        for k, v in params.items():
            if k in names:
                argv += ["-p", f"{k}:={ros_value(v)}"]  # type: ignore[arg-type]
        out.append(("+".join(group), argv))
    return out


def wait_for(
    path: Path, text: str, count: int, procs: list[subprocess.Popen], timeout: float
) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if path.read_text(errors="replace").count(text) >= count:
            return
        dead = [p for p in procs if p.poll() is not None]
        if dead:
            raise RuntimeError(
                f"a host process exited ({dead[0].args[0]}): "
                + path.read_text(errors="replace")[-3000:]
            )
        time.sleep(0.1)
    raise RuntimeError(
        f"no {count} x {text!r} within {timeout:g} s: " + path.read_text(errors="replace")[-3000:]
    )


def stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
    end = time.monotonic() + 15
    for p in procs:
        try:
            p.wait(max(end - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def run_row(layout: str, sched: str, seconds: float, key: Path, work: Path) -> dict[str, object]:
    """One run of the rig path: host processes up, then the emulator for `seconds` of
    plant time (the first WARMUP_S untimed); the emulator's stats and the load."""
    priority, latency = SCHEDULING[sched]
    rig_port, host_port = free_udp_port(), free_udp_port()
    params: dict[str, object] = {
        "preset": "paper-sim",
        "key_file": str(key),
        "bind_port": host_port,
        "rig_port": rig_port,
        "thread_priority": priority,
        "cpu_dma_latency": latency,
    }
    env = isolated_env()
    log = work / f"host-{layout}-{sched}.log"
    procs: list[subprocess.Popen] = []
    cmds = host_commands(HOST_LAYOUTS[layout], params)
    with open(log, "w") as out:
        try:
            for _name, argv in cmds:
                procs.append(
                    subprocess.Popen(
                        argv,
                        stdout=out,
                        stderr=subprocess.STDOUT,
                        stdin=subprocess.DEVNULL,
                        env=env,
                        start_new_session=True,
                    )
                )
            nodes = sum(len(g) for g in HOST_LAYOUTS[layout])
            wait_for(log, "started (", nodes, procs, START_TIMEOUT_S)
            stats_path = work / f"rig-{layout}-{sched}.json"
            rig_argv = [
                sys.executable,
                "-m",
                "msbs_rig.emulator_cli",
                "--mode",
                "realtime",
                "--preset",
                "paper-sim",
                "--scenario",
                "square",
                "--port",
                str(rig_port),
                "--host-port",
                str(host_port),
                "--key-file",
                str(key),
                "--duration",
                str(seconds),
                "--round-trip-from",
                str(WARMUP_S),
                "--stats",
                str(stats_path),
                "--thread-priority",
                str(priority),
                "--cpu-dma-latency",
                str(latency),
            ]
            load0 = os.getloadavg()[0]
            rig = subprocess.run(
                rig_argv,
                capture_output=True,
                text=True,
                env=env,
                timeout=60 + 5 * seconds,
                start_new_session=True,
            )
            if rig.returncode != 0:
                raise RuntimeError(f"rig_emulator failed: {rig.stderr[-2000:]}")
            stats = json.loads(stats_path.read_text())
            stats.update(
                load_1min=[load0, os.getloadavg()[0]],
                rig_warnings=[ln for ln in rig.stderr.splitlines() if "warning" in ln],
            )
        finally:
            stop(procs)
    host_log = log.read_text(errors="replace")
    stats["host_scheduling"] = sorted(
        {
            ln.split("scheduling ", 1)[1].rstrip(")")
            for ln in host_log.splitlines()
            if "started (" in ln and "scheduling " in ln
        }
    )
    stats["host_refusals"] = sorted(
        {
            ln.split("]: ", 1)[-1]
            for ln in host_log.splitlines()
            if "refused" in ln or "cannot be opened" in ln
        }
    )
    return stats


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--seconds",
        type=float,
        default=5.0,
        help=f"plant time per row (the first {WARMUP_S:g} s untimed)",
    )
    ap.add_argument("--floor-seconds", type=float, default=3.0, help="per floor segment")
    ap.add_argument(
        "--rows",
        default=",".join(DEFAULT_ROWS),
        help="comma-separated LAYOUT-SCHEDULING, layouts "
        f"{'/'.join(HOST_LAYOUTS)}, scheduling {'/'.join(SCHEDULING)}",
    )
    args = ap.parse_args()
    rows = [r.strip() for r in args.rows.split(",") if r.strip()]
    for r in rows:
        layout, _, sched = r.rpartition("-")
        if layout not in HOST_LAYOUTS or sched not in SCHEDULING:
            ap.error(
                f"--rows: {r!r} is not LAYOUT-SCHEDULING with LAYOUT one of "
                f"{', '.join(HOST_LAYOUTS)} and SCHEDULING one of {', '.join(SCHEDULING)}"
            )
    results: dict[str, object] = {"seconds": args.seconds, "warmup_s": WARMUP_S, "rows": {}}
    print(
        f"rig round trip at 2 kHz, {args.seconds:g} s per row ({WARMUP_S:g} s warm-up), "
        f"floor {args.floor_seconds:g} s before each row; load {os.getloadavg()[0]:.2f}"
    )
    with tempfile.TemporaryDirectory(prefix="bench-rig-") as tmp:
        work = Path(tmp)
        key = work / "rig.key"
        subprocess.run(
            [sys.executable, "-m", "msbs_rig.emulator_cli", "--make-key", str(key)],
            check=True,
            capture_output=True,
        )
        for r in rows:
            layout, _, sched = r.rpartition("-")
            floor = floor_segment(*SCHEDULING[sched], args.floor_seconds)
            try:
                rt = run_row(layout, sched, args.seconds, key, work)
            except (RuntimeError, subprocess.TimeoutExpired) as exc:
                print(f"  {r}: FAILED: {exc}")
                results["rows"][r] = {"error": str(exc), "floor": floor}  # type: ignore[index]
                continue
            floor_late = float(floor[f"late_{LATE_US}us_pct"])  # type: ignore[arg-type]
            late = float(rt["round_trip_late_pct"])
            against = ratio_to_floor(late, floor)
            ratio = against["ratio"] if against["ratio"] is not None else float("inf")
            lo, hi = against["ratio_interval_95"]  # type: ignore[misc]
            hi_text = "?" if hi is None else f"{hi:.3g}"
            p99_ratio = float(rt["round_trip_p99_us"]) / float(floor["p99_us"])  # type: ignore[arg-type]
            results["rows"][r] = {
                "round_trip": rt,
                "floor": floor,  # type: ignore[index]
                "late_ratio": ratio,
                "late_ratio_interval_95": [lo, hi],
                "floor_late_wakes": against["floor_late_wakes"],
                "p99_over_floor_p99": p99_ratio,
            }
            for why in [*floor["refused"], *rt["host_refusals"], *rt["rig_warnings"]]:  # type: ignore[misc]
                print(f"  {r}: {why}")
            print(
                f"  {r:>16}: round trip p50 {rt['round_trip_p50_us']:.0f} / p99 "
                f"{rt['round_trip_p99_us']:.0f} / p99.9 {rt['round_trip_p99_9_us']:.0f} / "
                f"max {rt['round_trip_max_us']:.0f} us over {rt['round_trip_timed']} samples; "
                f"{late:.2f} % not answered within {rt['control_period_us']:.0f} us "
                f"(floor {floor_late:.2f} % of wakes > {LATE_US} us late: ratio "
                f"{ratio:.3g} [95 %: {lo:.3g}-{hi_text}]); p99 {p99_ratio:.1f}x the floor's p99 "
                f"{floor['p99_us']:.0f} us;"
                f" host {', '.join(rt['host_scheduling'])}, load "  # type: ignore[arg-type]
                f"{rt['load_1min'][0]:.1f}-{rt['load_1min'][1]:.1f}"
            )  # type: ignore[index]
    write("bench_rig_roundtrip", results)


if __name__ == "__main__":
    main()
