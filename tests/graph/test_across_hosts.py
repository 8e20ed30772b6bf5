"""The graph spread over two hosts (issue 11, item 4; docs/graph.md, "Across hosts"):
two network namespaces on this machine joined by a veth pair stand for the rig computer
(plant + CCD: on a rig, the hardware bridge) and the workstation (estimator, controller
and the recorder). Each namespace has only its loopback and its end of the link, with a
link-local address made inside it; the host's network is never touched. Discovery is
ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET (multicast over the link), or unicast to
ROS_STATIC_PEERS; Fast DDS is held to UDP (FASTDDS_BUILTIN_TRANSPORTS=UDPv4), so its
shared-memory transport, which would work between namespaces of one machine, cannot
carry the loop past the link. The lockstep run across the link equals `msbs sim`."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

import msbs_bag as bag
from msbs.loop.simulator import settings, simulate
from msbs_bringup.node_params import commands, node_parameters
from msbs_bringup.processes import executable
from msbs_report.report import COMMAND, STATE, load_run

pytestmark = pytest.mark.slow

DURATION = 1.2  # the metrics start at 1 s
STEPS = 2400
# Link-local (169.254/16, RFC 3927): never routed, and here only inside the namespaces.
ADDRESSES = ("169.254.211.1", "169.254.211.2")


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)


@pytest.fixture
def two_hosts() -> Iterator[tuple[str, str]]:
    """Two namespaces "rig" and "workstation" joined by a veth pair, removed after."""
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command (iproute2): cannot make network namespaces here")
    tag = f"msbs{os.getpid()}"
    names = (f"{tag}-rig", f"{tag}-ws")
    made: list[str] = []
    try:
        for ns in names:
            proc = _ip("netns", "add", ns)
            if proc.returncode != 0:
                pytest.skip(
                    f"cannot make a network namespace here (ip netns add: "
                    f"{proc.stderr.strip()}); needs root or CAP_SYS_ADMIN"
                )
            made.append(ns)
        # Made inside the first namespace, its peer moved into the second: no step of the
        # pair exists in the host's namespace.
        steps = [
            (
                "-n",
                names[0],
                "link",
                "add",
                "veth0",
                "type",
                "veth",
                "peer",
                "name",
                "veth1",
                "netns",
                names[1],
            )
        ]
        for ns, dev, addr in zip(names, ("veth0", "veth1"), ADDRESSES, strict=True):
            steps += [
                ("-n", ns, "link", "set", "lo", "up"),
                ("-n", ns, "addr", "add", f"{addr}/24", "dev", dev),
                ("-n", ns, "link", "set", dev, "up"),
                ("-n", ns, "link", "set", dev, "multicast", "on"),
                # DDS discovery's multicast group (239.255.0.1) leaves by the link.
                ("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev),
            ]
        for step in steps:
            proc = _ip(*step)
            if proc.returncode != 0:
                pytest.skip(
                    f"cannot set up the veth link (ip {' '.join(step)}: {proc.stderr.strip()})"
                )
        yield names
    finally:
        for ns in made:
            _ip("netns", "del", ns)


def _link_bytes(ns: str, dev: str) -> int:
    proc = subprocess.run(
        ["ip", "netns", "exec", ns, "cat", "/proc/net/dev"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    for line in proc.stdout.splitlines():
        if line.strip().startswith(f"{dev}:"):
            fields = line.split(":", 1)[1].split()
            return int(fields[0]) + int(fields[8])  # received + sent bytes
    raise AssertionError(f"{dev} not in {ns}: {proc.stdout}")


def _held_steps(path: Path, topic: str) -> int:
    try:
        series = bag.read_series(path, topics=None)
    except bag.BagError:
        return 0  # not written yet
    if topic not in series:
        return 0
    field = "step" if topic == STATE else "sample_index"
    return len(np.unique(series[topic][field]))


@pytest.mark.parametrize("discovery", ["SUBNET", "STATIC_PEERS"])
def test_lockstep_loop_across_a_veth_link_equals_the_simulator(
    two_hosts: tuple[str, str], tmp_path: Path, discovery: str
) -> None:
    rig, ws = two_hosts
    values = settings("paper-sim", "square", "dfcf")
    params = node_parameters(
        values,
        {"lockstep": True, "duration": DURATION, "wait_for": "recorder", "lockstep_timeout": 60.0},
    )
    # The two loop processes of the `pairs` layout (the balance, which the plant is not
    # told to wait for here, is left out).
    argvs = dict(commands(params, "pairs"))
    plant_argv = argvs["plant+ccd_sensor"]
    control_argv = argvs["disturbance_estimator+controller"]
    path = tmp_path / "across"
    recorder = [
        str(executable("msbs_bringup", "recorder")),
        "--ros-args",
        "-p",
        f"output:={path}",
        "-p",
        "discovery_period:=0.2",
        "-p",
        "use_sim_time:=true",
    ]
    base = {**os.environ, "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4", "PYTHONUNBUFFERED": "1"}
    if discovery == "SUBNET":
        envs = {
            rig: {**base, "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"},
            ws: {**base, "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"},
        }
    else:  # unicast discovery to the other host only
        envs = {
            rig: {
                **base,
                "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                "ROS_STATIC_PEERS": ADDRESSES[1],
            },
            ws: {
                **base,
                "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                "ROS_STATIC_PEERS": ADDRESSES[0],
            },
        }
    logs = {name: open(tmp_path / f"{name}.log", "w") for name in ("plant", "control", "recorder")}
    procs = []
    try:
        for ns, name, argv in (
            (ws, "recorder", recorder),
            (ws, "control", control_argv),
            (rig, "plant", plant_argv),
        ):
            procs.append(
                subprocess.Popen(
                    ["ip", "netns", "exec", ns, *argv],
                    stdout=logs[name],
                    stderr=subprocess.STDOUT,
                    env=envs[ns],
                    start_new_session=True,
                )
            )
        deadline = time.monotonic() + 300.0
        while time.monotonic() < deadline:
            assert all(p.poll() is None for p in procs), [p.returncode for p in procs]
            if _held_steps(path, STATE) == STEPS and _held_steps(path, COMMAND) == STEPS:
                break
            time.sleep(1.0)  # the recorder flushes its bag once a second
        else:
            pytest.fail(
                f"the bag did not reach {STEPS} states and commands in 300 s: "
                f"{_held_steps(path, STATE)} states; logs in {tmp_path}"
            )
    finally:
        for p in reversed(procs):  # the recorder last, so it holds everything sent
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        for f in logs.values():
            f.close()
    # The loop's messages crossed the link (DDS over UDP: several MB for 2400 steps).
    crossed = _link_bytes(rig, "veth0")
    print(f"{discovery}: {crossed / 1e6:.1f} MB over the veth link for {STEPS} steps")
    assert crossed > STEPS * 5 * 100
    run = load_run(path, duration_s=DURATION)  # refuses a bag that misses any step
    got = run.metrics()
    want = simulate(values, DURATION).metrics()
    for key in ("swing_mm", "max_dev_mm", "rms_dev_mm", "estimate_error_rms_N"):
        assert got[key] == pytest.approx(want[key], rel=1e-9), key
