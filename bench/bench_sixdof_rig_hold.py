"""Whether the 6-DOF rig run holds the rod at 1 kHz (or --period) against the Python rig
emulator, and how often: runs bench/sixdof_rig_hold_checks.py (pytest: the composed host
process alone, and the whole `msbs run --dof 6 --rig` with its runner) --rounds times
each, and prints the pass count of each check and the first line of each failure
(docs/bridge.md, "The 6-DOF bridge"). A measurement, not a test: the checks pass in most
runs here, not all, and the kinds of failure are what is left to mend (a cold start
tripping the rig's 25 ms watchdog, the rod leaving its support during the lift-off's
rest). Writes bench/results/bench_sixdof_rig_hold.json.

    scripts/in-env python bench/bench_sixdof_rig_hold.py --rounds 5
    scripts/in-env python bench/bench_sixdof_rig_hold.py --rounds 3 --period 0.0005   # 2 kHz
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path

from common import machine, write

ROOT = Path(__file__).resolve().parent.parent
CHECKS = Path(__file__).with_name("sixdof_rig_hold_checks.py")
NAMES = ("composed_rig_run", "whole_rig_run")  # the checks' test names, by -k


def one(name: str, period: float) -> tuple[bool, str]:
    """One pytest run of check `name` at control period `period` [s]: passed, and the
    failure's first telling line."""
    env = dict(os.environ, MSBS_RIG_HOLD_PERIOD=repr(period))
    # The checks take their helpers from the suite (conftest: the session's ROS domain,
    # wait_for_line; host_witness; test_run_rig.free_udp_port).
    paths = [str(ROOT / "tests"), str(ROOT / "tests" / "graph")]
    env["PYTHONPATH"] = os.pathsep.join([*paths, env.get("PYTHONPATH", "")])
    argv = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "conftest"]
    done = subprocess.run(
        [*argv, str(CHECKS), "-k", name], cwd=ROOT, env=env, capture_output=True, text=True,
        timeout=900,
    )  # fmt: skip
    if done.returncode == 0:
        return True, ""
    why = re.findall(r"\[rig6 +[\d.]+ s\] (.*)|run failed its verdict: (.*)", done.stdout)
    said = next((a or b for a, b in why if "watchdog" in (a or b) or "gap" in (a or b)), "")
    return False, said or done.stdout.strip().splitlines()[-1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3, help="runs of each check")
    ap.add_argument("--period", type=float, default=0.001, help="control period [s] of both sides")
    args = ap.parse_args()
    if not 0.0 < args.period <= 0.01:
        ap.error(f"--period {args.period}: give a control period in (0, 0.01] s")
    out: dict[str, object] = {"machine": machine(), "rounds": args.rounds, "period": args.period}
    for name in NAMES:
        results = [one(name, args.period) for _ in range(args.rounds)]
        held = sum(ok for ok, _ in results)
        why = [w for ok, w in results if not ok]
        print(f"{name}: held {held} of {args.rounds}" + (f"; failures: {why}" if why else ""))
        out[name] = {"held": held, "runs": args.rounds, "failures": why}
    print(f"bench_sixdof_rig_hold: load {machine()['load']}")
    print(f"wrote {write('bench_sixdof_rig_hold', out)}")


if __name__ == "__main__":
    main()
