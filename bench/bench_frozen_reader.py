"""Whether a stopped reader blocks its writer (msbs_graph.middleware, "Shared memory").

A writer process publishes three std_msgs/Float64 topics at 2 kHz, as plant_sim publishes
its state, and times every publish(); a reader process in another process subscribes to
all three and is stopped (SIGSTOP) `--stops` times for `--stop-s` each, then continued
(SIGCONT). Two rows, one after the other in a DDS domain of the bench's own, under
LOCALHOST discovery as `msbs run` sets it:

- **shared memory**: the writer as every ROS 2 process is by default (rmw_fastrtps under
  LOCALHOST: a shared-memory transport and UDP);
- **msbs loop process**: the writer set up as a loop node's process is
  (middleware.without_shared_memory: UDP on the loopback only).

Per row: the publishes, the longest one [ms] and when, how many took more than 50 ms, and
what the reader received. A publish that blocks for a whole stop is the failure: a plant
blocked in publish() steps no physics and trips no watchdog. The stop lands inside the
reader's critical section only sometimes, so a row that shows no block says little alone;
a row with shared memory that blocks says the hazard is real on this machine today.

    scripts/in-env python bench/bench_frozen_reader.py [--stops 50] [--stop-s 0.3]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from common import isolated_env, write

TOPICS = 3
PERIOD_S = 0.0005
BLOCK_MS = 50.0  # a publish this long is a block, not host noise (floor p99.9 ~ 13 ms)


def writer(duration: float, loop_process: bool, out: Path) -> int:
    """The writer role: publish for `duration` s, then write the publish times to `out`."""
    if loop_process:
        from msbs_graph import middleware

        kept = middleware.without_shared_memory()
        if kept is not None:
            print(f"bench_frozen_reader: shared memory kept: {kept}", file=sys.stderr)
    import rclpy
    from std_msgs.msg import Float64

    rclpy.init()
    node = rclpy.create_node("frozen_reader_writer")
    pubs = [node.create_publisher(Float64, f"/bench/frozen/x{i}", 10) for i in range(TOPICS)]
    msg = Float64()
    t0 = time.monotonic()
    deadline, k = t0, 0
    longest: list[tuple[float, float]] = []
    while time.monotonic() - t0 < duration:
        deadline += PERIOD_S
        wait = deadline - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        a = time.monotonic()
        for p in pubs:
            msg.data = float(k)
            p.publish(msg)
        took = time.monotonic() - a
        longest.append((took * 1e3, a - t0))
        k += 1
    node.destroy_node()
    rclpy.shutdown()
    longest.sort(reverse=True)
    blocks = [(round(ms, 1), round(t, 2)) for ms, t in longest if ms > BLOCK_MS]
    out.write_text(json.dumps({"publishes": k, "longest": longest[:5], "blocks": blocks}))
    return 0


def reader(duration: float, out: Path) -> int:
    """The reader role: count what arrives for `duration` s, then write it to `out`."""
    import rclpy
    from std_msgs.msg import Float64

    rclpy.init()
    node = rclpy.create_node("frozen_reader_reader")
    got = [0]

    def on_msg(_msg: Float64) -> None:
        got[0] += 1

    subs = [
        node.create_subscription(Float64, f"/bench/frozen/x{i}", on_msg, 10) for i in range(TOPICS)
    ]
    end = time.monotonic() + duration
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    del subs
    node.destroy_node()
    rclpy.shutdown()
    out.write_text(json.dumps({"received": got[0]}))
    return 0


def row(loop_process: bool, stops: int, stop_s: float, tmp: Path) -> dict[str, object]:
    """One row: the reader, then the writer, the stops, both results."""
    env = isolated_env()
    me = [sys.executable, __file__]
    run_s = stops * (stop_s + 0.25) + 4.0
    rd, wr = tmp / f"reader-{loop_process}.json", tmp / f"writer-{loop_process}.json"
    role = ["--loop-process"] if loop_process else []
    sub = subprocess.Popen(
        [*me, "--role", "reader", "--run-s", str(run_s + 4.0), "--out", str(rd)],
        env=env,
        start_new_session=True,
    )
    procs = [sub]
    try:
        time.sleep(2.0)  # the reader has joined
        pub = subprocess.Popen(
            [*me, "--role", "writer", "--run-s", str(run_s), "--out", str(wr), *role],
            env=env,
            start_new_session=True,
        )
        procs.append(pub)
        time.sleep(2.0)  # matched and publishing
        for _ in range(stops):
            os.kill(sub.pid, signal.SIGSTOP)
            time.sleep(stop_s)
            os.kill(sub.pid, signal.SIGCONT)
            time.sleep(0.25)
        if pub.wait(timeout=run_s + 60) != 0 or sub.wait(timeout=60) != 0:
            codes = (pub.returncode, sub.returncode)
            raise SystemExit(f"bench_frozen_reader: a role failed (exit codes {codes})")
    finally:
        for p in procs:  # on an error: nothing of the bench's left running
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGCONT)
                os.killpg(p.pid, signal.SIGKILL)
    return {**json.loads(wr.read_text()), **json.loads(rd.read_text())}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stops", type=int, default=50, help="times the reader is stopped")
    ap.add_argument("--stop-s", type=float, default=0.3, help="length of each stop [s]")
    ap.add_argument("--role", choices=("writer", "reader"), help=argparse.SUPPRESS)
    ap.add_argument("--run-s", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--loop-process", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role == "writer":
        return writer(args.run_s, args.loop_process, args.out)
    if args.role == "reader":
        return reader(args.run_s, args.out)
    if args.stops < 1 or not 0.01 <= args.stop_s <= 10.0:
        ap.error("--stops must be >= 1 and --stop-s 0.01-10 s")
    import tempfile

    rows: dict[str, object] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, loop in (("shared memory", False), ("msbs loop process", True)):
            r = row(loop, args.stops, args.stop_s, Path(tmp))
            rows[label] = r
            longest = r["longest"][0] if r["longest"] else (0.0, 0.0)
            print(
                f"{label:>20}: {r['publishes']} publishes of {TOPICS} topics, longest "
                f"{longest[0]:.1f} ms (at {longest[1]:.2f} s), {len(r['blocks'])} over "
                f"{BLOCK_MS:g} ms {r['blocks'][:4]}; the reader received {r['received']} "
                f"({args.stops} stops of {args.stop_s:g} s)",
                flush=True,
            )
    write("frozen_reader", {"stops": args.stops, "stop_s": args.stop_s, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
