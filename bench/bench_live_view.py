r"""The loop's cost of the live view (`msbs run --live`, msbs_bringup.live_view_node):
CPU per control period of the loop's processes and, in real time, the share of commands
in time, without and with the live view, interleaved (baseline, live, baseline, live, ...)
so a change in a shared machine's load hits both alike.

With the live view a Foxglove client is connected for the whole run (a WebSocket client
in this process, subscribed to every channel: the worst case, as the live view takes a
topic only while someone watches it); its message count per channel is in the results.
The loop's figures are the nodes' own (their final /diagnostics:
`process_cpu_per_cycle_us`, the CPU of the node's whole process from its first loop cycle
to its last over the cycles; `commands_in_time_pct`), so start-up and shutdown do not
count, and nothing but the live view is added to the graph. The live view's own process
is given from /proc (CPU seconds over its life, and as a share of one CPU).

The figure that carries from one run to the next is the **ratio** live / baseline of the
median CPU per period (1.00: no cost), and the difference in commands in time; beside them
the absolute figures of each run.

    scripts/in-env python bench/bench_live_view.py     # ~1-2 min: lockstep 2 x 2 runs
                                                       # of 1 s, real time 2 x 2 runs of 4 s
    scripts/in-env python bench/bench_live_view.py --repeat 3 --mode realtime
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import statistics
import threading
import time
from pathlib import Path
from typing import Any

from common import msbs, run_sampled, write

NODES = ("plant", "ccd_sensor", "disturbance_estimator", "controller")
MODES = ("lockstep", "real time")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Client(threading.Thread):
    """A Foxglove client of the run's live view: connects once it listens, subscribes to
    every channel it advertises, counts the messages of each until the server closes."""

    def __init__(self, port: int, give_up_s: float) -> None:
        super().__init__(daemon=True)
        self.port = port
        self.give_up_s = give_up_s
        self.counts: dict[str, int] = {}
        self.error = ""
        self.stop = threading.Event()

    def run(self) -> None:
        from websockets.exceptions import ConnectionClosed
        from websockets.sync.client import connect

        from msbs_bringup.live_view_node import SUBPROTOCOL

        deadline = time.monotonic() + self.give_up_s
        while not self.stop.is_set():
            try:
                ws = connect(
                    f"ws://127.0.0.1:{self.port}", subprotocols=[SUBPROTOCOL], open_timeout=5
                )
                break
            except OSError as exc:
                if time.monotonic() > deadline:
                    self.error = f"no live view on port {self.port}: {exc}"
                    return
                time.sleep(0.1)
        else:
            return
        topics: dict[int, str] = {}
        with ws:
            while not self.stop.is_set():
                try:
                    raw = ws.recv(timeout=0.5)
                except TimeoutError:
                    continue
                except ConnectionClosed:
                    return
                if isinstance(raw, str):
                    op = json.loads(raw)
                    if op.get("op") == "advertise":
                        subs = []
                        for ch in op["channels"]:
                            sid = len(topics) + 1
                            topics[sid] = ch["topic"]
                            subs.append({"id": sid, "channelId": ch["id"]})
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                elif raw[:1] == b"\x01":
                    topic = topics.get(int.from_bytes(raw[1:5], "little"), "?")
                    self.counts[topic] = self.counts.get(topic, 0) + 1


def run_watched(argv: list[str], live: bool, duration: float) -> tuple[Any, Any, Client | None]:
    """Run `argv` (an `msbs run`) sampled (common.run_sampled): (process, samples, the
    client); with `live`, on a free port given as `--live PORT` and with a Client
    subscribed to every channel meanwhile."""
    client = None
    if live:
        port = _free_port()
        argv = [*argv, "--live", str(port)]
        client = Client(port, give_up_s=120.0)
        client.start()
    try:
        proc, per = run_sampled(argv, timeout=120 + 20 * duration)
    finally:
        if client is not None:
            client.stop.set()
            client.join(timeout=10)
    return proc, per, client


def with_client_counts(row: dict[str, Any], client: Client | None) -> dict[str, Any]:
    """`row` with the messages the client got per channel (SystemExit if it got none)."""
    if client is not None:
        if client.error or not client.counts:
            raise SystemExit(f"the live view's client got nothing: {client.error or 'no data'}")
        row["client_messages"] = dict(sorted(client.counts.items()))
    return row


def one_run(mode: str, duration: float, live: bool) -> dict[str, Any]:
    """One `msbs run` (square, PID), with or without --live and a client."""
    argv = msbs(
        "run",
        "--json",
        "--quiet",
        "--scenario",
        "square",
        "--controller",
        "pid",
        "--duration",
        str(duration),
        # Lateness is what is measured here, not a reason to fail the run.
        "--late-limit",
        "100",
        *(["--lockstep"] if mode == "lockstep" else []),
    )
    proc, per, client = run_watched(argv, live, duration)
    if proc.returncode != 0:
        raise SystemExit(f"msbs run failed ({' '.join(argv)}):\n{proc.stderr[-3000:]}")
    s = json.loads(proc.stdout)
    nodes = {name.rsplit("/", 1)[-1]: kv for name, kv in s["nodes"].items()}
    cpu = {n: float(nodes[n].get("process_cpu_per_cycle_us", "nan")) for n in NODES}
    # Composed (real time's default here): every node reports its one process's CPU.
    composed = s.get("compose") == "all"
    loop_cpu = cpu["plant"] if composed else sum(cpu.values())
    steps = int(s["steps"])
    view = per.get("live_view", {})
    row: dict[str, Any] = {
        "mode": mode,
        "live": live,
        "compose": s.get("compose"),
        "duration_s": duration,
        "steps": steps,
        "plant_rate_hz": float(nodes["plant"].get("mean_rate_hz", "nan")),
        "steps_per_wall_s": s.get("steps_per_s"),
        "commands_in_time_pct": s.get("commands_in_time_pct"),
        "loop_cpu_us_per_cycle": loop_cpu,
        "cpu_us_per_cycle": {"loop": loop_cpu} if composed else cpu,
        "live_view_process": view,
        "live_view_cpu_us_per_step": 1e6 * view["cpu_s"] / steps if view else None,
    }
    return with_client_counts(row, client)


def _median(rows: list[dict[str, Any]], key: str) -> float:
    vals = [float(r[key]) for r in rows if r.get(key) is not None]
    return statistics.median(vals) if vals else math.nan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=4.0, help="real-time run length [s]")
    ap.add_argument(
        "--lockstep-duration", type=float, default=1.0, help="lockstep run length [simulated s]"
    )
    ap.add_argument(
        "--mode", choices=("lockstep", "realtime"), action="append", help="default: both"
    )
    ap.add_argument("--repeat", type=int, default=2, help="pairs (baseline, live) per mode")
    ap.add_argument("--name", default="live_view", help="bench/results/<name>.json")
    args = ap.parse_args()
    modes = [m.replace("realtime", "real time") for m in (args.mode or ["lockstep", "realtime"])]
    rows: list[dict[str, Any]] = []
    print(f"{'mode':<9} {'live':<5} {'loop us/period':>14} {'in time %':>9} {'view CPU %':>10}")
    for mode in modes:
        d = args.lockstep_duration if mode == "lockstep" else args.duration
        for rep in range(args.repeat):
            for live in (False, True):
                r = one_run(mode, d, live)
                r["repeat"] = rep
                rows.append(r)
                it = r["commands_in_time_pct"]
                view = r["live_view_process"].get("cpu_pct") if live else None
                print(
                    f"{mode:<9} {'yes' if live else 'no':<5} "
                    f"{r['loop_cpu_us_per_cycle']:14.1f} "
                    f"{'-' if it is None else f'{it:.1f}':>9} "
                    f"{'-' if view is None else f'{view:.1f}':>10}",
                    flush=True,
                )
    summary: dict[str, dict[str, float]] = {}
    for mode in modes:
        base = [r for r in rows if r["mode"] == mode and not r["live"]]
        live = [r for r in rows if r["mode"] == mode and r["live"]]
        b, v = _median(base, "loop_cpu_us_per_cycle"), _median(live, "loop_cpu_us_per_cycle")
        summary[mode] = {
            "runs_each": len(base),
            "baseline_loop_cpu_us_median": b,
            "live_loop_cpu_us_median": v,
            "live_over_baseline": v / b if b else math.nan,
            "baseline_in_time_pct_median": _median(base, "commands_in_time_pct"),
            "live_in_time_pct_median": _median(live, "commands_in_time_pct"),
            "live_view_cpu_us_per_step_median": _median(live, "live_view_cpu_us_per_step"),
        }
    print("\nmedian loop CPU per period, live / baseline:")
    for mode, s in summary.items():
        line = (
            f"  {mode:<9} {s['baseline_loop_cpu_us_median']:7.1f} -> "
            f"{s['live_loop_cpu_us_median']:7.1f} us  ({s['live_over_baseline']:.2f}x)"
        )
        if mode == "real time":
            line += (
                f"; in time {s['baseline_in_time_pct_median']:.1f} -> "
                f"{s['live_in_time_pct_median']:.1f} %"
            )
        print(line)
    load = Path("/proc/loadavg").read_text().split()[:3]
    print(f"load average {' '.join(load)}")
    write(args.name, {"rows": rows, "summary": summary, "load_average": load})


if __name__ == "__main__":
    main()
