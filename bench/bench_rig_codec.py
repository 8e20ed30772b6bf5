"""Cost per datagram of the authenticated rig protocol (version 2) against the 2 kHz budget.

Times, in this process, with timeit: every function once per round, 40 rounds, the best
round of each (interleaved, so a load spike on a shared machine hits all alike):
- decode of a SAMPLE and encode of a COMMAND (rig_protocol, session key), and the host's
  per-sample path without sockets: decode + Endpoint.receive (handshake and sequence
  window) + encode of the answering COMMAND;
- the tag primitives alone on an 80-byte datagram: keyed BLAKE2s-128 (the one used,
  state copied per datagram), HMAC-SHA256 (hmac.digest, and with precomputed pads), and
  zlib.crc32 (what version 1 checked);
- with `--baseline FILE` (a version 1 rig_protocol.py, e.g.
  `git show <commit>:src/msbs_plant/msbs_rig/protocol.py > /tmp/rp1.py`): its
  decode and encode on the same machine in the same run, for the before/after ratio.

Prints microseconds per datagram, ratios, and the share of one 500 us control period the
host's per-sample path takes; writes bench/results/bench_rig_codec.json. Under load
(2 shared vCPUs here) only the ratios carry over; say the load with the numbers.
"""

from __future__ import annotations

import argparse
import hashlib
import hmac
import importlib.util
import os
import sys
import timeit
import zlib
from pathlib import Path
from types import ModuleType

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import write

from msbs_rig import protocol as rp
from msbs_rig import session as rs

PERIOD_US = 500.0


ROUNDS = 40


def best_us(funcs: dict[str, object], number: int) -> dict[str, float]:
    """Microseconds per call of each function: the best of ROUNDS interleaved rounds of
    `number` calls."""
    best = dict.fromkeys(funcs, float("inf"))
    for _ in range(ROUNDS):
        for name, fn in funcs.items():
            t = timeit.timeit(fn, number=number)  # type: ignore[arg-type]
            best[name] = min(best[name], t / number * 1e6)
    return best


def load_baseline(path: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location("rig_protocol_v1", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--number", type=int, default=5_000, help="calls per round")
    ap.add_argument("--baseline", help="a version 1 rig_protocol.py to compare with")
    args = ap.parse_args()
    n = args.number

    keys = rp.Keys(os.urandom(rp.KEY_SIZE))
    host = rs.Endpoint(keys, rp.ROLE_HOST, (rp.Sample, rp.Status), 8000.0, 0x2222)
    rig = rs.Endpoint(keys, rp.ROLE_RIG, (rp.Command,), 8000.0, 0x1111)
    rig.receive(rig.decode(host.encode(host.hello(0, 500_000, 1000, 110.0))), 0)
    host.receive(host.decode(rig.encode(rig.hello(0, 500_000, 1000, 110.0, 50.0, 0.0, 0.3))), 0)
    rig.receive(rig.decode(host.encode(host.hello(0, 500_000, 1000, 110.0, seq=1))), 0)
    assert host.bound and rig.bound
    sample = rp.Sample(12, 0.156, -3.5, 42.0, 11, 0, 7, 123456789)
    data = rig.encode(sample)
    command = rp.Command(12, -9.5, 8, 555, rp.CMD_ENABLE)
    mac = host.mac
    assert mac is not None

    funcs: dict[str, object] = {
        "decode_sample_us": lambda: rp.decode(data, keys, mac),
        "encode_command_us": lambda: rp.encode(command, keys, mac),
    }
    seq = [100]

    def per_sample() -> None:
        seq[0] += 1
        msg = host.decode(rig.encode(sample._replace(seq=seq[0])))
        host.receive(msg, seq[0] * 125_000)
        host.encode(command)

    funcs["_host_path_and_rig_encode"] = per_sample
    funcs["_rig_encode"] = lambda: rig.encode(sample)

    body = data[: -rp.TAG_SIZE]
    key = os.urandom(32)
    b2 = hashlib.blake2s(key=key, digest_size=16, person=b"msbsDATA")

    def blake() -> bytes:
        h = b2.copy()
        h.update(body)
        return h.digest()

    ipad = hashlib.sha256(bytes(x ^ 0x36 for x in key.ljust(64, b"\0")))
    opad = hashlib.sha256(bytes(x ^ 0x5C for x in key.ljust(64, b"\0")))

    def hmac_pre() -> bytes:
        i = ipad.copy()
        i.update(body)
        o = opad.copy()
        o.update(i.digest())
        return o.digest()[:16]

    assert hmac_pre() == hmac.digest(key, body, "sha256")[:16]
    funcs["tag_blake2s_us"] = blake
    funcs["tag_hmac_sha256_us"] = lambda: hmac.digest(key, body, "sha256")
    funcs["tag_hmac_sha256_precomputed_us"] = hmac_pre
    funcs["crc32_us"] = lambda: zlib.crc32(body)

    if args.baseline:
        v1 = load_baseline(args.baseline)
        d1 = v1.encode(v1.Sample(12, 0.156, -3.5, 42.0, 11, 0, 7, 123456789))
        c1 = v1.Command(12, -9.5, 8, 555, v1.CMD_ENABLE)
        funcs["v1_decode_sample_us"] = lambda: v1.decode(d1)
        funcs["v1_encode_command_us"] = lambda: v1.encode(c1)

    load = os.getloadavg()[0]
    r = best_us(funcs, n)
    # The per-sample path includes the rig's encode (for a fresh sequence number).
    r["host_path_us"] = r.pop("_host_path_and_rig_encode") - r.pop("_rig_encode")
    print(
        f"rig codec, {n} calls x {ROUNDS} interleaved rounds, best; load {load:.2f} -> "
        f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs"
    )
    for k, v in r.items():
        print(f"  {k:34s} {v:7.3f} us")
    print(
        f"  tag: BLAKE2s / HMAC-SHA256 = {r['tag_blake2s_us'] / r['tag_hmac_sha256_us']:.2f}"
        f" (precomputed pads {r['tag_blake2s_us'] / r['tag_hmac_sha256_precomputed_us']:.2f})"
        f", BLAKE2s / CRC-32 = {r['tag_blake2s_us'] / r['crc32_us']:.1f}"
    )
    if args.baseline:
        print(
            f"  v2 / v1: decode {r['decode_sample_us'] / r['v1_decode_sample_us']:.2f}x, "
            f"encode {r['encode_command_us'] / r['v1_encode_command_us']:.2f}x"
        )
    share = r["host_path_us"] / PERIOD_US
    print(
        f"  host per-sample path {r['host_path_us']:.2f} us = {share * 100:.2f} % of the "
        f"{PERIOD_US:g} us period"
    )
    write(
        "bench_rig_codec",
        {"number": n, "rounds": ROUNDS, "load": load, "results_us": r, "period_share": share},
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
