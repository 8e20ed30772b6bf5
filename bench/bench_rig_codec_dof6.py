"""Cost per datagram of rig protocol version 4 (the 6-DOF rig: msbs_rig.protocol_dof6)
against version 3's on the same machine in the same run.

Times with timeit, ROUNDS interleaved rounds of `--number` calls, the best round of each:
encode and decode of the 10-coil SAMPLE (258 B) and COMMAND (125 B), and version 3's
SAMPLE (80 B) and COMMAND (52 B) for the ratio. Prints microseconds per datagram and
encode+decode per datagram; under load (2 shared vCPUs here) only the ratios carry over.
"""

from __future__ import annotations

import argparse
import os
import timeit

from msbs_rig import protocol as rp
from msbs_rig import protocol_dof6 as p6

ROUNDS = 20


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--number", type=int, default=5_000, help="calls per round")
    n = ap.parse_args().number
    keys = rp.Keys(os.urandom(rp.KEY_SIZE))
    ses = keys.session(0x1111, 0x2222)
    c = p6.codec()
    s6 = p6.Sample6(12, (0.12, 1e-4, -2e-4, 1e-3, -1e-3), 31, (1.5,) * 10, (-9.5,) * 10, 11, 0)
    c6 = p6.Command6(12, tuple(0.5 * j for j in range(10)), 8, 555, rp.CMD_ENABLE)
    s3 = rp.Sample(12, 0.156, -3.5, 42.0, 11, 0, 7, 123456789)
    c3 = rp.Command(12, -9.5, 8, 555, rp.CMD_ENABLE)
    ds6, dc6 = c.encode(s6, keys, ses), c.encode(c6, keys, ses)
    ds3, dc3 = rp.encode(s3, keys, ses), rp.encode(c3, keys, ses)
    funcs = {
        "v4 encode SAMPLE": lambda: c.encode(s6, keys, ses),
        "v4 decode SAMPLE": lambda: c.decode(ds6, keys, ses),
        "v4 encode COMMAND": lambda: c.encode(c6, keys, ses),
        "v4 decode COMMAND": lambda: c.decode(dc6, keys, ses),
        "v3 encode SAMPLE": lambda: rp.encode(s3, keys, ses),
        "v3 decode SAMPLE": lambda: rp.decode(ds3, keys, ses),
        "v3 encode COMMAND": lambda: rp.encode(c3, keys, ses),
        "v3 decode COMMAND": lambda: rp.decode(dc3, keys, ses),
    }
    best = dict.fromkeys(funcs, float("inf"))
    for _ in range(ROUNDS):
        for name, fn in funcs.items():
            best[name] = min(best[name], timeit.timeit(fn, number=n) / n * 1e6)
    for name, us in best.items():
        print(f"{name:20s} {us:6.2f} us")
    for v in ("v4", "v3"):
        for t in ("SAMPLE", "COMMAND"):
            both = best[f"{v} encode {t}"] + best[f"{v} decode {t}"]
            print(f"{v} {t:8s} encode+decode {both:6.2f} us")
    print(f"load average {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
