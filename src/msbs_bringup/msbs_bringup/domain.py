"""A DDS domain of the run's own: `msbs run`, `msbs demo`, the bench and the tests use one
unless the user set ROS_DOMAIN_ID (then that one, printed), and keep discovery on this
machine unless the user set ROS_AUTOMATIC_DISCOVERY_RANGE.

Why: two graphs on one domain take each other's messages (two `msbs run --lockstep`
started together on domain 0 both stopped near step 410: each plant took the other's
commands). A domain id is a machine-wide resource, so picking one at random (from the
pid, as the tests did) still collides now and then; instead a run claims a domain:

* a lock file per domain id in a directory every user of the machine shares
  (`/tmp/msbs-domains`, or MSBS_DOMAIN_LOCK_DIR), held with flock(LOCK_EX | LOCK_NB) for
  the life of the process that claimed it. The kernel drops the lock when that process
  exits however it exits (SIGKILL, crash), so no stale lock outlives its run and no
  clean-up is needed; two runs started in the same instant cannot both get one id;
* and, since not every DDS user on the machine takes these locks (another checkout, a
  hand-started `ros2 run` on a domain it chose), an id whose UDP port block is bound by
  any socket on this machine is skipped: RTPS binds its discovery and user ports at
  7400 + 250 * domain + 0..249 (the spec's default port mapping, used by Fast DDS and
  Cyclone DDS alike), and /proc/net/udp{,6} lists every bound port of this network
  namespace.

The ids tried are 1..101 and 215..232, the ranges whose ports stay clear of Linux's
ephemeral port range (32768..60999) for every participant index; 0 is everyone's
default and is never picked. The children of the process (the node processes) inherit
ROS_DOMAIN_ID from its environment and need no lock of their own.

Pure Python (no rclpy): the test suite's conftest uses it too.
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterable, Mapping, MutableMapping
from dataclasses import dataclass, field
from pathlib import Path

from msbs.params import ParamError

DOMAIN_VAR = "ROS_DOMAIN_ID"
RANGE_VAR = "ROS_AUTOMATIC_DISCOVERY_RANGE"
LOCK_DIR_VAR = "MSBS_DOMAIN_LOCK_DIR"
DEFAULT_LOCK_DIR = Path("/tmp/msbs-domains")
DEFAULT_RANGE = "LOCALHOST"
RANGES = ("SUBNET", "LOCALHOST", "OFF", "SYSTEM_DEFAULT")
# ROS 2's documented safe domain ids on Linux (docs.ros.org, "The ROS_DOMAIN_ID").
POOL: tuple[int, ...] = (*range(1, 102), *range(215, 233))
DOMAIN_MAX = 232
# RTPS default port mapping: PB + DG * domain (+ offsets and 2 * participant index).
PORT_BASE, DOMAIN_GAIN = 7400, 250


class DomainError(ParamError):
    """ROS_DOMAIN_ID or ROS_AUTOMATIC_DISCOVERY_RANGE that cannot be used, or no free
    domain; the message says which and what to do."""


@dataclass
class Domain:
    """The domain a run uses: `source` is "ROS_DOMAIN_ID" (the user's, respected as is)
    or "private" (claimed here: `lock` is held until `release()` or process exit)."""

    domain_id: int
    source: str
    discovery_range: str
    lock: Path | None = None
    _fd: int | None = field(default=None, repr=False)

    def apply(self, environ: MutableMapping[str, str] | None = None) -> None:
        """Put the domain and discovery range into `environ` (default: os.environ, which
        rclpy in this process and every child process read)."""
        env = os.environ if environ is None else environ
        env[DOMAIN_VAR] = str(self.domain_id)
        env[RANGE_VAR] = self.discovery_range

    def describe(self) -> str:
        """One line for a run's output."""
        how = "private, claimed for this run" if self.source == "private" else f"from {self.source}"
        return f"{self.domain_id} ({how}), discovery {self.discovery_range}"

    def summary(self) -> dict[str, object]:
        """The fields a `--json` summary carries."""
        return {
            "ros_domain_id": self.domain_id,
            "ros_domain_source": self.source,
            "discovery_range": self.discovery_range,
        }

    def release(self) -> None:
        """Drop the claim on the domain (close the lock file); safe to call twice."""
        if self._fd is not None:
            os.close(self._fd)  # closing the last descriptor drops the flock
            self._fd = None

    def __enter__(self) -> Domain:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def user_domain(environ: Mapping[str, str]) -> int | None:
    """The user's ROS_DOMAIN_ID, validated; None when unset or empty (as rmw treats it)."""
    text = environ.get(DOMAIN_VAR, "").strip()
    if not text:
        return None
    try:
        value = int(text)
    except ValueError:
        raise DomainError(
            f"{DOMAIN_VAR}={text!r} is not an integer; unset it to get a private domain"
        ) from None
    if not 0 <= value <= DOMAIN_MAX:
        raise DomainError(f"{DOMAIN_VAR}={value} is out of range: allowed 0..{DOMAIN_MAX}")
    return value


def discovery_range(environ: Mapping[str, str]) -> str:
    """The user's ROS_AUTOMATIC_DISCOVERY_RANGE, validated, else LOCALHOST."""
    text = environ.get(RANGE_VAR, "").strip()
    if not text:
        return DEFAULT_RANGE
    if text.upper() not in RANGES:
        raise DomainError(f"{RANGE_VAR}={text!r} is unknown: allowed {', '.join(RANGES)}")
    return text.upper()


def bound_udp_ports() -> set[int]:
    """Local ports of every bound UDP socket in this network namespace."""
    ports: set[int] = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if len(fields) > 1 and ":" in fields[1]:
                ports.add(int(fields[1].rsplit(":", 1)[1], 16))
    return ports


def ports_of(domain_id: int) -> range:
    """The UDP port block RTPS uses for `domain_id`."""
    start = PORT_BASE + DOMAIN_GAIN * domain_id
    return range(start, start + DOMAIN_GAIN)


def lock_dir(environ: Mapping[str, str]) -> Path:
    """The shared lock directory, made world-writable and sticky (like /tmp) so every
    user of the machine claims from the same set of locks."""
    path = Path(environ.get(LOCK_DIR_VAR) or DEFAULT_LOCK_DIR)
    if not path.is_dir():
        try:
            path.mkdir(parents=True, exist_ok=True)
            if LOCK_DIR_VAR not in environ:
                path.chmod(0o1777)
        except OSError as exc:
            raise DomainError(
                f"cannot make the domain lock directory {path}: {exc}; set "
                f"{DOMAIN_VAR} or {LOCK_DIR_VAR}"
            ) from None
    return path


def _try_lock(path: Path) -> int | None:
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
    except PermissionError:  # another user's lock file: a read-only descriptor locks too
        try:
            fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        except OSError:
            return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def claim(environ: Mapping[str, str] | None = None, pool: Iterable[int] = POOL) -> Domain:
    """The user's domain if ROS_DOMAIN_ID is set, else the first id of `pool` (tried from
    a pid-dependent start, so runs started together rarely contend for the same lock)
    that no other run holds and whose ports no socket on this machine has bound.

    The returned Domain holds its lock until `release()` or the process exits; call
    `apply()` to export it before creating any ROS context or child process."""
    env = os.environ if environ is None else environ
    rng = discovery_range(env)
    mine = user_domain(env)
    if mine is not None:
        return Domain(mine, DOMAIN_VAR, rng)
    ids = list(pool)
    if not ids:
        raise DomainError("no domain ids to choose from")
    start = os.getpid() % len(ids)
    directory = lock_dir(env)
    busy = bound_udp_ports()
    for domain_id in ids[start:] + ids[:start]:
        if not busy.isdisjoint(ports_of(domain_id)):
            continue
        lock = directory / f"domain-{domain_id}.lock"
        fd = _try_lock(lock)
        if fd is None:
            continue
        # A run that started between the port scan and the lock may already be there.
        if bound_udp_ports().isdisjoint(ports_of(domain_id)):
            return Domain(domain_id, "private", rng, lock, fd)
        os.close(fd)
    raise DomainError(
        f"every private DDS domain ({len(ids)} ids) is in use on this machine "
        f"(locks in {directory}); set {DOMAIN_VAR} to choose one"
    )
