"""Shared fixtures of the workspace tests: an isolated in-process ROS 2 graph.

Each test gets its own rclpy Context on a DDS domain private to this pytest run,
with discovery kept on localhost (unless ROS_AUTOMATIC_DISCOVERY_RANGE is set), so
concurrent runs on one machine (other checkouts, CI, `msbs run`) do not see each
other's topics. The domain is MSBS_TEST_DOMAIN_ID if set, else the user's ROS_DOMAIN_ID
if set, else one claimed for the session by msbs_bringup.domain (a lock held until
pytest exits, on an id no socket on the machine uses); the header names it. rclpy is
imported inside the fixtures: tests of the pure-Python cores can use this conftest
without ROS.

Fixtures:
  ros_domain_id  -> int, the run's domain
  ros_context    -> rclpy Context, initialised on that domain, shut down after; a test
                    marked `own_domain` gets one on a domain claimed for it alone
  ros_executor   -> SingleThreadedExecutor on ros_context, shut down after
  make_node      -> make_node(name, **node_kwargs) creates a Node in ros_context,
                    adds it to ros_executor and destroys it after the test
  spin_until     -> spin_until(predicate, timeout_sec=10.0) spins ros_executor
                    until predicate() is true; returns whether it became true
"""

from __future__ import annotations

import faulthandler
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

WORKSPACE = Path(__file__).resolve().parent.parent

# The session's domain (its lock is held as long as this object lives).
_DOMAIN: Any = None


def _claim_domain() -> Any:
    from msbs_bringup import domain

    override = os.environ.get("MSBS_TEST_DOMAIN_ID")
    if override is not None:
        try:
            value = int(override)
        except ValueError:
            raise pytest.UsageError(
                f"MSBS_TEST_DOMAIN_ID must be an integer, got {override!r}"
            ) from None
        if not 0 <= value <= domain.DOMAIN_MAX:
            raise pytest.UsageError(
                f"MSBS_TEST_DOMAIN_ID must be in 0..{domain.DOMAIN_MAX}, got {value}"
            )
        return domain.Domain(value, "MSBS_TEST_DOMAIN_ID", domain.discovery_range(os.environ))
    try:
        return domain.claim()
    except domain.DomainError as exc:
        raise pytest.UsageError(str(exc)) from None


def pytest_configure(config: pytest.Config) -> None:
    # Read by the RMW when a participant is created: set before any test runs,
    # and inherited by node processes that tests start.
    global _DOMAIN
    _DOMAIN = _claim_domain()
    _DOMAIN.apply()


def pytest_report_header(config: pytest.Config) -> str:
    return f"ros domain: {_DOMAIN.describe()} (source {_DOMAIN.source})"


@pytest.fixture(scope="session")
def workspace() -> Path:
    """The workspace root (the directory holding src/, install/, tests/)."""
    return WORKSPACE


@pytest.fixture(scope="session")
def ros_domain_id() -> int:
    return int(os.environ["ROS_DOMAIN_ID"])


def _own_domain() -> Any:
    """A domain claimed for one test (released after it), whatever the session's is.

    The session's domain holds every endpoint its tests and their node processes made:
    Fast DDS forgets those of a participant that vanished unannounced (a killed process, a
    lost goodbye on a loaded machine) only when its lease runs out, and a CI run saw one
    still listed 30 s on. A test that counts a topic's endpoints uses a domain no other
    test has touched."""
    from msbs_bringup import domain

    environ = {k: v for k, v in os.environ.items() if k != domain.DOMAIN_VAR}
    try:
        return domain.claim(environ)
    except domain.DomainError as exc:
        pytest.fail(f"own_domain: {exc}")


@pytest.fixture
def ros_context(request: pytest.FixtureRequest, ros_domain_id: int) -> Iterator[Any]:
    import rclpy
    from rclpy.context import Context

    from msbs_graph import middleware

    own = _own_domain() if request.node.get_closest_marker("own_domain") else None
    middleware.use_profile()  # the Fast DDS timings of every msbs process
    context = Context()
    rclpy.init(context=context, domain_id=ros_domain_id if own is None else own.domain_id)
    try:
        yield context
    finally:
        if context.ok():
            rclpy.shutdown(context=context)
        if own is not None:
            own.release()


@pytest.fixture
def ros_executor(ros_context: Any) -> Iterator[Any]:
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=ros_context)
    try:
        yield executor
    finally:
        executor.shutdown()


@pytest.fixture
def make_node(ros_context: Any, ros_executor: Any) -> Iterator[Callable[..., Any]]:
    from rclpy.node import Node

    nodes: list[Node] = []

    def factory(name: str, **node_kwargs: Any) -> Node:
        node = Node(name, context=ros_context, **node_kwargs)
        nodes.append(node)
        ros_executor.add_node(node)
        return node

    yield factory
    for node in reversed(nodes):
        ros_executor.remove_node(node)
        node.destroy_node()


def wait_for_line(proc: Any, text: str, timeout_s: float = 120.0) -> str:
    """Read `proc`'s stdout (text mode) until a line contains `text`; returns everything
    read (up to the end of the chunk that held the line). A process that ends first, or a
    timeout, fails with the output so far.

    Reads the pipe's descriptor itself (os.read), never through the text wrapper: a
    readline() there buffers every line of the chunk it reads, and select() then waits on
    an empty pipe while the awaited line sits in the buffer (a node that prints its
    warning and its "started" line in one write hung here until the timeout). The caller
    may go on with proc.communicate(): nothing read is left in the wrapper."""
    import codecs
    import selectors

    fd = proc.stdout.fileno()
    decoder = codecs.getincrementaldecoder("utf-8")(errors="replace")
    out = ""
    sel = selectors.DefaultSelector()
    sel.register(fd, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            if not sel.select(timeout=0.2):
                continue
            chunk = os.read(fd, 65536)
            # From the start of the line the last read ended in: a line split across reads
            # counts once it is whole (or the pipe ended).
            start = out.rfind("\n") + 1
            out += decoder.decode(chunk, final=not chunk)
            whole = out[start:] if not chunk else out[start : out.rfind("\n") + 1]
            if text in whole:
                return out
            if not chunk:
                break
    finally:
        sel.close()
    raise AssertionError(f"no line with {text!r} within {timeout_s} s: {out[-3000:]}")


def unclean_exits(summary: dict[str, Any]) -> dict[str, int]:
    """The processes of an `msbs run --json` summary that exited nonzero, less those the
    runner reported as failed teardowns (nonzero after their final report: the run's
    results are complete, and the runner said so on stderr)."""
    teardown = summary.get("teardown_exit_codes", {})
    return {n: c for n, c in summary["exit_codes"].items() if c != 0 and n not in teardown}


def wait_until(predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.005) -> bool:
    """Poll `predicate` (no ROS) until it holds or `timeout_s` passes; whether it held."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() >= deadline:
            return False
        time.sleep(poll_s)
    return True


@pytest.fixture
def spin_until(ros_executor: Any) -> Callable[..., bool]:
    from trigger_call import spun

    return spun(ros_executor)


def udp_ports(pid: int) -> set[int]:
    """The local ports of the UDP sockets process `pid` holds (from /proc), as `ss -ulp`
    shows them; empty once it has ended."""
    inodes = set()
    try:
        for fd in Path(f"/proc/{pid}/fd").iterdir():
            link = os.readlink(fd)
            if link.startswith("socket:["):
                inodes.add(link[8:-1])
    except OSError:
        return set()
    ports = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            if fields[9] in inodes:
                ports.add(int(fields[1].rsplit(":", 1)[1], 16))
    return ports


def child_processes(pid: int) -> dict[int, str]:
    """The processes whose parent is `pid`: pid -> command line (from /proc)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            if ppid == pid:
                out[int(d.name)] = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, ValueError, IndexError):
            continue
    return out


# ------------------------------------------------------------------ a hung test
# A test still running after HUNG_AFTER_S is hung (the slowest take 1-3 min on a loaded
# 2-vCPU machine). CI keeps only the tail of the output, where pytest's own
# faulthandler_timeout (pytest.ini, the backstop) prints the bottom of the stacks and no
# test name: so this prints every thread's stack and then, last, the test's name, and
# fails that test alone (an exception raised in the main thread), so the rest of the
# suite still runs. A main thread stuck in C that never returns is ended after
# HUNG_GRACE_S more, the name again the last line.
HUNG_AFTER_S = float(os.environ.get("MSBS_TEST_HUNG_AFTER_S", "600"))
HUNG_GRACE_S = 60.0


class TestHungError(Exception):
    """Raised in the main thread of a test that ran past HUNG_AFTER_S."""


def _on_hung(_signum: int, _frame: object) -> None:
    raise TestHungError(f"the test ran for more than {HUNG_AFTER_S:g} s: hung (stacks above)")


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Any:
    main = threading.main_thread()
    if threading.current_thread() is not main or not hasattr(signal, "pthread_kill"):
        return (yield)
    done = threading.Event()

    def watch() -> None:
        if done.wait(HUNG_AFTER_S):
            return
        sys.stderr.write(f"\n=== HUNG: {item.nodeid} after {HUNG_AFTER_S:g} s; stacks:\n")
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        sys.stderr.write(f"=== HUNG: {item.nodeid}: failing it, the suite goes on\n")
        sys.stderr.flush()
        signal.pthread_kill(main.ident or 0, signal.SIGUSR2)
        if not done.wait(HUNG_GRACE_S):
            sys.stderr.write(
                f"=== HUNG: {item.nodeid}: stuck in C for {HUNG_GRACE_S:g} s more: exit\n"
            )
            sys.stderr.flush()
            os._exit(1)

    previous = signal.signal(signal.SIGUSR2, _on_hung)
    watcher = threading.Thread(target=watch, name="msbs-hung-test-watch", daemon=True)
    watcher.start()
    try:
        return (yield)
    finally:
        done.set()
        signal.signal(signal.SIGUSR2, previous)
